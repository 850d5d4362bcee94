"""The shipped policies (``policies/<name>/weights.pt`` and ``card.json``): package data of br2lab,
found as ``br2lab.policies`` (``br2lab.resources``). This file only makes the folder a package."""
