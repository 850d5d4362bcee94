"""Argument types and options shared by the ``br2lab`` subcommands (one definition each).

Bad input is an ``argparse`` error: exit status 2 and a message naming the option.
"""

from __future__ import annotations

import argparse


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


def add_model_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", metavar="NAME|FILE", default=None,
                        help="the rod model in use: a name under models/ (or $BR2LAB_MODEL_DIR) "
                             "or a model file; default: nominal")


def add_cache_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="where tip tables are cached (default $BR2LAB_CACHE_DIR or "
                             "~/.cache/br2lab)")


def load_model_arg(args: argparse.Namespace):
    """The ``ModelFile`` that ``--model`` names (a ``ModelFileError``, exit 2, when unknown)."""
    from br2lab.physics.modelfile import load_model

    return load_model(args.model)
