"""The shipped model files (``models/<name>.json``): package data of br2lab, found as
``br2lab.models`` (``br2lab.resources``). This file only makes the folder a package."""
