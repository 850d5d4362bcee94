"""The shipped rig files (``rigs/<name>.toml``, ``--rig NAME``): package data of br2lab, found as
``br2lab.rigs`` (``br2lab.resources``). This file only makes the folder a package."""
