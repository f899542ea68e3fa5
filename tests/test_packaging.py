"""Packaging matches the tree: a wheel built from a clean copy of the repository, installed in
a fresh virtual environment, runs `lifedet demo` and `lifedet verify` with the default specs
from a folder outside the repository (so package data, not the checkout, is what is found).

The venv gets the wheel alone (`--no-deps`), then a `.pth` file naming the site-packages of the
interpreter running the tests, so it finds the dependencies already installed there and the test
needs no network beyond what building a wheel needs. Not `--system-site-packages`: that is the
*base* interpreter's folder, which lacks them when the tests themselves run in a venv (as most
users run them). A `.pth` path line is only added to `sys.path`, after the venv's own folder, and
the `.pth` files in it are not run: the outer environment's editable lifedet stays invisible, and
the test checks that the wheel's modules are the ones imported.
"""
from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _clean_copy(dst: Path) -> None:
    """The files git would check out (tracked, plus new files not ignored)."""
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    for rel in filter(None, out):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to know which files are part of the repository")
    src = tmp_path_factory.mktemp("clone")
    _clean_copy(src)
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = dist.glob("lifedet-*.whl")
    return whl


def test_wheel_ships_every_data_file_and_no_phantom(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for m in ("orbilander", "orbilander-authors", "orbilander-authors-testnet", "tiger"):
        assert f"lifedet/missions/{m}.toml" in names
    specs = {n for n in names if n.startswith("verify/default_specs/")}
    assert specs == {f"verify/default_specs/{f.name}" for f in (ROOT / "specs").glob("*.toml")}
    assert "lifedet/experiments/templates/index.html.j2" in names
    # the verifier's kernels, built with the package (their source ships for the digest check)
    assert "verify/abstraction/kernels.c" in names
    if shutil.which("cc"):
        assert any(n.startswith("verify/abstraction/_kernels.") and n.endswith(".so") for n in names)
    assert not any(n.startswith(("tests/", "benchmarks/", "scripts/")) for n in names)


def test_default_specs_are_the_repository_specs():
    """`specs/` (what users copy and edit) and the shipped set are the same files."""
    ours = {p.name: p.read_bytes() for p in (ROOT / "specs").glob("*.toml")}
    shipped = {p.name: p.read_bytes() for p in (ROOT / "verify" / "default_specs").glob("*.toml")}
    assert ours == shipped, "copy specs/*.toml to verify/default_specs/ (they must stay identical)"


def _running_site_packages() -> list[str]:
    """The folders this interpreter finds installed packages in: its environment's (a venv's own,
    plus the base's if it was made with system site packages) and the user's, if enabled."""
    dirs = list(site.getsitepackages())
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    return [d for d in dict.fromkeys(dirs) if os.path.isdir(d)]


def _venv_with(wheel: Path, env_dir: Path) -> Path:
    """A new venv holding the wheel, which sees the running environment's packages: its python."""
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # the running pip installs into the new venv (pip >= 22.3; saves the venv its own pip); the
    # wheel goes in before the .pth exists, so pip sees no outer lifedet to replace
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        "--no-index", str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    (Path(purelib) / "_lifedet_test_running_env.pth").write_text(
        "".join(f"{d}\n" for d in _running_site_packages()), encoding="utf-8")
    return py


@pytest.mark.slow
def test_installed_wheel_solves_and_verifies(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    py = _venv_with(wheel, env_dir)
    # as a user's shell would run it: no PYTHONPATH pointing at a checkout
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run([str(py), "-c", "import lifedet, verify; print(lifedet.__file__); print(verify.__file__)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(str(env_dir) in w for w in where), where  # the wheel, not the checkout
    if shutil.which("cc"):  # the installed kernels load (their digest matches the shipped source)
        r = subprocess.run([str(py), "-c", "from verify.abstraction import native; print(native.available())"],
                           cwd=work, env=env, capture_output=True, text=True, check=True)
        assert r.stdout.strip() == "True", r.stderr
    exe = env_dir / "bin" / "lifedet"
    # the installed solver and verifier: a quick solve, then `verify` of the committed policy
    # (the demo itself is tested in-process, tests/lifedet/cli/test_demo.py)
    solve = subprocess.run([str(exe), "solve", "--precision", "1e-2", "--quiet", "-o", "quick.npz"], cwd=work,
                           env=env, capture_output=True, text=True, timeout=600)
    assert solve.returncode == 0 and (work / "quick.npz").exists(), solve.stderr[-2000:]
    shutil.copy(ROOT / "reports" / "policies" / "orbilander-lambda-0.72.npz", work / "policy.npz")
    ver = subprocess.run([str(exe), "verify", "policy.npz", "--json"], cwd=work, env=env,
                         capture_output=True, text=True, timeout=600)
    assert ver.returncode in (0, 1), ver.stderr[-2000:]
    rep = json.loads(ver.stdout)
    assert rep["summary"]["total"] == sum(p.read_text().count("[[property]]") for p in (ROOT / "specs").glob("*.toml"))
    assert "default_specs" in rep["specs"]
