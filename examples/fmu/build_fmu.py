"""Build ``tank.fmu``, the quadruple-tank FMU, from ``quadtank.c`` and ``modelDescription.xml``.

    python examples/fmu/build_fmu.py [OUT.fmu]        # default: examples/fmu/tank.fmu

Needs a C compiler (``cc``, or ``$CC``) and FMPy, whose FMI 2.0 headers it compiles
against (``pip install 'umodel[fmu]'``). The FMU holds the binary for this machine only
(``binaries/<platform>/quadtank.so``), its model description and its source.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "quadtank.c"
DESCRIPTION = HERE / "modelDescription.xml"
MODEL_IDENTIFIER = "quadtank"

#: no fused multiply-add (-ffp-contract=off): every rounding as written in the source, so
#: that the Python twin (twin.py) reproduces the FMU bit for bit
CFLAGS = ["-O2", "-ffp-contract=off", "-fPIC", "-shared", "-std=c99", "-Wall",
          "-Wno-unused-parameter"]


def build_fmu(out: str | Path = HERE / "tank.fmu", cc: str | None = None) -> Path:
    """Compile the model and pack it as an FMI 2.0 co-simulation FMU at ``out``.

    Returns
    -------
    Path
        The FMU written.
    """
    import fmpy

    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    if fmpy.system == "windows":
        raise SystemExit("build_fmu.py builds on Linux and macOS (cc); on Windows compile "
                         "quadtank.c into binaries/win64/quadtank.dll by hand")
    cc = cc or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise SystemExit("build_fmu.py: no C compiler found (set CC)")
    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / f"{MODEL_IDENTIFIER}{fmpy.sharedLibraryExtension}"
        cmd = [cc, *CFLAGS, f"-I{headers}", "-o", str(lib), str(SOURCE), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"build_fmu.py: {' '.join(cmd)} failed:\n{done.stderr}")
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(out.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(DESCRIPTION, "modelDescription.xml")
            zf.write(lib, f"binaries/{fmpy.platform}/{lib.name}")
            zf.write(SOURCE, f"sources/{SOURCE.name}")
        part.replace(out)
    return out


if __name__ == "__main__":
    print(build_fmu(*sys.argv[1:2]))
