"""benchmarks/slim_wheels.py: the device wheels without the members no run imports."""

import subprocess
import sys
import zipfile
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "slim_wheels.py"


def _wheel(path: Path, members: list[str]) -> None:
    """A wheel-shaped zip holding `members` and a RECORD naming each of them."""
    dist = path.name.split("-")[0] + "-3.17.0.dist-info"
    record = "".join(f"{m},sha256=x,1\n" for m in members) + f"{dist}/RECORD,,\n"
    with zipfile.ZipFile(path, "w") as z:
        for m in members:
            z.writestr(m, "x")
        z.writestr(f"{dist}/RECORD", record)


def test_drops_test_models_studio_and_the_viewer_wheels_keeps_the_rest(tmp_path):
    wheels = tmp_path / ".whl"
    wheels.mkdir()
    mjx = ["mujoco/mjx/__init__.py", "mujoco/mjx/test_data/a.xml", "mujoco/mjx/_src/io.py"]
    mj = ["mujoco/__init__.py", "mujoco/experimental/studio/s.so", "mujoco/experimental/implot/i"]
    _wheel(wheels / "mujoco_mjx-3.17.0-py3-none-any.whl", mjx)
    _wheel(wheels / "mujoco-3.17.0-cp312-cp312-linux.whl", mj)
    _wheel(wheels / "brax-0.14.2-py3-none-any.whl", ["brax/__init__.py", "brax/test_data/x"])
    _wheel(wheels / "flask-3.1.3-py3-none-any.whl", ["flask/__init__.py"])
    for _ in range(2):  # a second pass changes nothing
        subprocess.run([sys.executable, str(SCRIPT), str(wheels)], check=True)

    def members(name):
        with zipfile.ZipFile(wheels / name) as z:
            names = z.namelist()
            record = z.read(next(n for n in names if n.endswith("RECORD"))).decode()
        return [n for n in names if not n.endswith("RECORD")], record

    kept, record = members("mujoco_mjx-3.17.0-py3-none-any.whl")
    assert kept == [mjx[0], mjx[2]] and "test_data" not in record and mjx[2] in record
    kept, record = members("mujoco-3.17.0-cp312-cp312-linux.whl")
    assert kept == [mj[0], mj[2]] and "studio" not in record and mj[2] in record
    assert members("brax-0.14.2-py3-none-any.whl")[0] == ["brax/__init__.py", "brax/test_data/x"]
    assert sorted(p.name for p in wheels.iterdir()) == [
        "brax-0.14.2-py3-none-any.whl",
        "mujoco-3.17.0-cp312-cp312-linux.whl",
        "mujoco_mjx-3.17.0-py3-none-any.whl",
    ]
    full = sorted(p.name for p in (tmp_path / ".whl_full").iterdir())
    assert full == [
        "flask-3.1.3-py3-none-any.whl",
        "mujoco-3.17.0-cp312-cp312-linux.whl",
        "mujoco_mjx-3.17.0-py3-none-any.whl",
    ]
    with zipfile.ZipFile(tmp_path / ".whl_full" / "mujoco_mjx-3.17.0-py3-none-any.whl") as z:
        assert mjx[1] in z.namelist()  # the original is kept whole
    # A wheel fetched anew beside an earlier original is slimmed too.
    _wheel(wheels / "mujoco_mjx-3.17.0-py3-none-any.whl", mjx)
    subprocess.run([sys.executable, str(SCRIPT), str(wheels)], check=True)
    assert members("mujoco_mjx-3.17.0-py3-none-any.whl")[0] == [mjx[0], mjx[2]]
