"""The shipped arm descriptions (``arms/<name>.toml``, ``docs/arms.md``): package data of
br2lab, found as ``br2lab.arms`` (``br2lab.resources``). This file only makes the folder a
package."""
