"""Argument types and options shared by the ``br2lab`` subcommands (one definition each).

Bad input is an ``argparse`` error: exit status 2 and a message naming the option.
"""

from __future__ import annotations

import argparse
import os


def parse_loads(text: str) -> list[float]:
    """``--loads 0,6,9``: tip loads in grams."""
    try:
        loads = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0,6,9,12,18, got {text!r}")
    if not loads:
        raise argparse.ArgumentTypeError("give at least one load in grams")
    return loads


def bounded(cast, expected: str, ok, limit: str):
    """An argparse type: ``cast`` of the text, refused unless ``ok(value)``; the messages say
    what was expected, or the limit and the value given."""
    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not ok(value):
            shown = format(value, "g") if isinstance(value, float) else value
            raise argparse.ArgumentTypeError(f"{limit}, got {shown}")
        return value
    parse.__name__ = expected
    return parse


positive_int = bounded(int, "a positive integer", lambda v: v >= 1,
                       "expected a positive integer")
seed = bounded(int, "a non-negative integer", lambda v: v >= 0,
               "expected a non-negative integer")


def add_model_option(parser: argparse.ArgumentParser, *, arm: bool = True) -> None:
    """``--model`` and, for a command that takes any arm (``arm``), ``--arm``; both read by
    ``load_model_arg`` (``serve``: by ``Settings``). A command on a rig checks the rig drives
    the arm's channels (``RigConfig.check_arm``); ``doctor`` takes ``--model`` only (it reads
    ``BR2LAB_ARM`` with the service's other settings)."""
    parser.add_argument("--model", metavar="NAME|FILE", default=None,
                        help="the rod model in use: a name under models/ (or $BR2LAB_MODEL_DIR) "
                             "or a model file; default: the arm's nominal model")
    if arm:
        parser.add_argument("--arm", metavar="NAME|FILE", default=None,
                            help="the arm: a name under arms/ (or $BR2LAB_ARM_DIR) or an arm "
                                 "file; its nominal model unless --model names one, which must "
                                 "be of this arm; default $BR2LAB_ARM, else the model's arm "
                                 "(the BR² for the nominal model)")


def add_cache_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="where tip tables are cached (default $BR2LAB_CACHE_DIR or "
                             "~/.cache/br2lab)")


def load_model_arg(args: argparse.Namespace):
    """The ``ModelFile`` that ``--model`` and ``--arm`` (or ``$BR2LAB_ARM``) name: the model
    file, checked to be of the arm when both are given, or the arm's nominal model (a
    ``ModelFileError``, exit 2, when either is unknown or they disagree)."""
    from br2lab.physics.modelfile import load_model

    arm = None
    if hasattr(args, "arm"):                 # a command whose layers take any arm
        arm = args.arm or os.environ.get("BR2LAB_ARM") or None
    return load_model(args.model, arm=arm)
