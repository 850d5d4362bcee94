"""The physics: what a pressure does to the tip. Arm descriptions (``arm``: ``arms/<name>.toml``,
the channels, limits and parameters every layer reads), the Cosserat rod model (``model``), the
pressure lattice and its tip table per load (``workspace``), and model files, the one model in
use with its arm, units, provenance and hash (``modelfile``, whose files are validated field by
field with pydantic). NumPy/SciPy; ``docs/model.md`` and ``docs/arms.md`` are its specification.

May import: ``br2lab.units``, ``br2lab.resources``, ``br2lab`` (its version, in model files).
"""
