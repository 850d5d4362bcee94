"""The web UI's files: package data of br2lab, found as ``br2lab.web`` (``br2lab.resources``) and
served at ``/``. This file only makes the folder a package; it is not served."""
