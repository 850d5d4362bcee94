"""Build ``br2bridge.pyz``: the bridge as one file that ``python3`` 3.7+ runs with nothing
installed (pyserial, pure Python, travels inside it; pyzmq and nifpga, if the board has them,
are imported from its own site-packages).

    python hardware/make_zipapp.py [--out dist/br2bridge.pyz]     # from the repository root
    scp dist/br2bridge.pyz admin@172.22.11.2:/home/admin/br2bridge/
    python3 br2bridge.pyz --config br2bridge.json                 # on the myRIO

Needs pyserial where it runs (``pip install pyserial``): its package and its metadata (version,
BSD licence; each of its files carries its copyright) are copied in.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import zipapp
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
MAIN = "import sys\nfrom br2bridge.__main__ import main\nsys.exit(main())\n"
"""The archive's entry point (zipapp's own ``-m`` would drop main()'s exit status)."""


def build(out: Path) -> Path:
    import serial

    with tempfile.TemporaryDirectory() as tmp:
        staging = Path(tmp)
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        shutil.copytree(HERE / "br2bridge", staging / "br2bridge", ignore=ignore)
        shutil.copytree(Path(serial.__file__).parent, staging / "serial", ignore=ignore)
        for f in metadata.files("pyserial") or ():     # its metadata: version, BSD licence
            if f.parent.name.endswith(".dist-info") and f.name in ("METADATA", "LICENSE"):
                (staging / f.parent.name).mkdir(exist_ok=True)
                shutil.copy(f.locate(), staging / f.parent.name / f.name)
        (staging / "__main__.py").write_text(MAIN)
        out.parent.mkdir(parents=True, exist_ok=True)
        zipapp.create_archive(staging, out, interpreter="/usr/bin/env python3", compressed=True)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="dist/br2bridge.pyz", help="the archive to write")
    args = parser.parse_args(argv)
    print(f"wrote {build(Path(args.out))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
