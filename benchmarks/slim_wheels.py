"""Shrink the device wheels in `.whl/` so the carried tree stays under the device's 64 MiB.

The tracked tree grows with every committed run; `.whl/` (from `../shared/tools/device-wheels`)
holds parts no run imports: MJX's test models (`mujoco/mjx/test_data/`, read only by its own
tests) and MuJoCo's experimental Studio GUI (`mujoco/experimental/studio/`). This rewrites
those wheels without them (and without their RECORD lines); pip installs the result as
before. The wheels of the viewer's web stack (pyopengl, flask, flask_cors) are moved aside.

    python benchmarks/slim_wheels.py .whl   # originals go to .whl/../.whl_full/
"""

import argparse
import shutil
import zipfile
from pathlib import Path

DROP = {  # wheel name prefix -> member prefixes to leave out
    "mujoco_mjx-": ("mujoco/mjx/test_data/",),
    "mujoco-": ("mujoco/experimental/studio/",),
}
UNUSED = ("PyOpenGL-", "pyopengl-", "flask-", "Flask-", "flask_cors-", "Flask_Cors-")


def slim(src: Path, dst: Path, prefixes: tuple[str, ...]) -> None:
    """Copy wheel `src` to `dst` without the members under `prefixes`."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED, 9) as zout:
        for info in zin.infolist():
            if info.filename.startswith(prefixes):
                continue
            data = zin.read(info)
            if info.filename.endswith(".dist-info/RECORD"):
                lines = data.decode().splitlines(keepends=True)
                data = "".join(line for line in lines if not line.startswith(prefixes)).encode()
            zout.writestr(info, data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("wheels", type=Path, help="the wheel directory (.whl)")
    args = parser.parse_args()
    full = args.wheels.parent / ".whl_full"
    full.mkdir(exist_ok=True)
    for wheel in sorted(args.wheels.glob("*.whl")):
        if wheel.name.startswith(UNUSED):
            shutil.move(wheel, full / wheel.name)
            continue
        prefixes = next((p for name, p in DROP.items() if wheel.name.startswith(name)), None)
        if prefixes is None:
            continue
        with zipfile.ZipFile(wheel) as z:
            if not any(n.startswith(prefixes) for n in z.namelist()):
                continue  # slimmed already (a wheel fetched anew is slimmed again)
        shutil.move(wheel, full / wheel.name)
        slim(full / wheel.name, wheel, prefixes)
    size = sum(w.stat().st_size for w in args.wheels.glob("*.whl"))
    print(f"{args.wheels}: {size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
