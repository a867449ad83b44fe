"""Packaging: the sdist carries every tracked source, the metadata is single-sourced, and
``import torchlie`` refuses a broken install with an actionable message.

The sdist is built with ``python setup.py sdist`` into a temporary folder: a few seconds, no compile.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

import torchlie
from torchlie import _install_check

ROOT = Path(__file__).resolve().parents[1]
BUILD_OUTPUTS = (".so", ".o", ".pyd", ".dll", ".dylib", ".pyc", ".pyo")

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    tomllib = pytest.importorskip("tomli")


def _pyproject():
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def _git_tracked(*paths):
    """Files that git tracks under ``paths`` (and that exist: a deletion in progress is not
    expected in the sdist), or skip when git or a git checkout of this tree is missing: the
    suite run from an unpacked sdist has no git history to compare against (CI runs on a git
    clone, where these tests run)."""
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not available")
    top = subprocess.run([git, "rev-parse", "--show-toplevel"], cwd=ROOT, capture_output=True, text=True)
    if top.returncode != 0 or Path(top.stdout.strip()).resolve() != ROOT:
        pytest.skip("the source tree is not a git checkout")
    out = subprocess.run([git, "ls-files", "-z", "--", *paths], cwd=ROOT, capture_output=True, check=True)
    files = {p for p in out.stdout.decode().split("\0") if p}
    return {p for p in files if (ROOT / p).is_file()}


@pytest.fixture(scope="module")
def sdist(tmp_path_factory):
    """(member names relative to the sdist's top folder, PKG-INFO text, the csrc/ file contents)."""
    tracked = _git_tracked("csrc", "torchlie")
    tmp = tmp_path_factory.mktemp("sdist")
    # A fresh egg-info folder: setuptools adds every file listed in an existing
    # <name>.egg-info/SOURCES.txt to the sdist, which would hide a MANIFEST.in that misses them.
    cmd = [sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(tmp), "sdist", "-d", str(tmp / "dist")]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"sdist build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    (tarball,) = (tmp / "dist").glob("*.tar.gz")
    members, pkg_info, csrc = set(), None, {}
    with tarfile.open(tarball) as tar:
        for m in tar.getmembers():
            if not m.isfile():
                continue
            name = m.name.split("/", 1)[1]
            members.add(name)
            if name == "PKG-INFO":
                pkg_info = tar.extractfile(m).read().decode()
            elif name.startswith("csrc/"):
                csrc[name] = tar.extractfile(m).read().decode(errors="replace")
    return tracked, members, pkg_info, csrc


def test_metadata_without_torch(tmp_path):
    """The package's metadata (pip's first call into setup.py: egg_info / dist_info, which also
    asks build_ext for the extension's sources) is written without importing torch: torch is
    made unimportable in the child process."""
    code = (
        "import runpy, sys; sys.modules['torch'] = None; sys.argv = ['setup.py', '-q', 'egg_info', '--egg-base', "
        f"{str(tmp_path)!r}]; runpy.run_path('setup.py', run_name='__main__')"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (sources_txt,) = tmp_path.glob("*.egg-info/SOURCES.txt")
    listed = sources_txt.read_text().split()
    assert "csrc/library/registration.cpp" in listed and "setup.py" in listed


def test_sdist_has_every_tracked_source(sdist):
    tracked, members, _, _ = sdist
    assert any(p.endswith(".h") for p in tracked) and any(p.endswith(".cpp") for p in tracked)
    missing = sorted(tracked - members)
    assert not missing, f"tracked files missing from the sdist (MANIFEST.in): {missing}"


def test_sdist_has_no_build_outputs(sdist):
    _, members, _, _ = sdist
    outputs = sorted(p for p in members if p.endswith(BUILD_OUTPUTS) or p.startswith("build/"))
    assert not outputs, f"build outputs in the sdist: {outputs}"
    for name in ("LICENSE", "README.md", "pyproject.toml", "setup.py", "MANIFEST.in"):
        assert name in members, name


def test_sdist_includes_resolve(sdist):
    """Every ``#include "..."`` of the sdist's csrc/ resolves inside the sdist (beside the including
    file or under csrc/, setup.py's include_dirs), so an sdist install can compile."""
    _, _, _, csrc = sdist
    unresolved = []
    for name, text in csrc.items():
        here = os.path.dirname(name)
        for inc in re.findall(r'^\s*#\s*include\s*"([^"]+)"', text, flags=re.M):
            candidates = (os.path.normpath(os.path.join(here, inc)), os.path.normpath(os.path.join("csrc", inc)))
            if not any(c in csrc for c in candidates):
                unresolved.append(f"{name}: {inc}")
    assert not unresolved, f"includes not found in the sdist: {unresolved}"


def test_sdist_metadata(sdist):
    _, _, pkg_info, _ = sdist
    assert pkg_info is not None
    fields = dict(ln.split(": ", 1) for ln in pkg_info.splitlines() if ": " in ln and not ln.startswith(" "))
    assert fields["Name"] == "torchlie-groups"
    assert fields["Version"] == torchlie.__version__
    assert fields["License-Expression"] == "BSD-3-Clause"


def test_version_single_sourced():
    # read statically (setuptools' attr: without importing torch or the extension)
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'torchlie'):\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from setuptools.config.expand import read_attr\n"
        "print(read_attr('torchlie._version.__version__', root_dir=sys.argv[1]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == torchlie.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+([.\-+].*)?", torchlie.__version__)
    # one source: no version literal in setup.py or pyproject.toml
    project = _pyproject()["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert not re.search(r"\bversion\s*=", (ROOT / "setup.py").read_text())
    # the installed metadata (an editable or wheel install of this checkout) agrees
    try:
        installed = importlib.metadata.version("torchlie-groups")
    except importlib.metadata.PackageNotFoundError:
        installed = None
    if installed is not None:
        assert installed == torchlie.__version__


def test_license():
    text = (ROOT / "LICENSE").read_text()
    assert "BSD 3-Clause License" in text
    assert "Copyright (c) 2026, the torchlie authors" in text
    project = _pyproject()["project"]
    assert project["license"] == "BSD-3-Clause"
    assert project["license-files"] == ["LICENSE"]


def test_pyproject():
    data = _pyproject()
    project = data["project"]
    assert project["name"] == "torchlie-groups"
    assert project["dependencies"] == ["torch"]
    assert project["readme"] == "README.md" and (ROOT / "README.md").is_file()
    assert project["requires-python"] == ">=3.9"
    extras = project["optional-dependencies"]
    assert set(extras["test"]) >= {"pytest", "hypothesis", "mpmath", "scipy", "numpy", "kornia>=0.9.2",
                                   "opencv-python-headless"}
    assert set(extras["examples"]) >= {"numpy", "scipy", "kornia>=0.9.2", "opencv-python-headless", "matplotlib"}
    assert "pypose" in extras["bench"]
    assert "torch" in data["build-system"]["requires"]
    assert data["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "torchlie._version.__version__"}
    pytest_opts = data["tool"]["pytest"]["ini_options"]
    assert pytest_opts["testpaths"] == ["tests"]
    assert any(m.startswith("slow:") for m in pytest_opts["markers"])


def test_setup_builds_portable_binaries():
    """Run-time SIMD dispatch (csrc/simd/dispatch.h) instead of host-specific code generation."""
    for name in ("setup.py", "pyproject.toml"):
        assert "-march" not in (ROOT / name).read_text() and "-mtune" not in (ROOT / name).read_text(), name
    setup_py = (ROOT / "setup.py").read_text()
    assert 'glob.glob("csrc/**/*.cpp", recursive=True)' in setup_py


# ---- import-time checks (torchlie/_install_check.py) ----

def _fake_other_distribution(tmp_path, version="9.8.7"):
    """A site folder holding the metadata of PyPI's unrelated ``torchlie`` (metadata only)."""
    info = tmp_path / f"torchlie-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: torchlie\nVersion: {version}\n")
    return tmp_path


def test_other_distribution_is_refused(tmp_path, monkeypatch):
    _install_check.check_no_other_distribution()  # this environment is clean
    monkeypatch.syspath_prepend(str(_fake_other_distribution(tmp_path)))
    with pytest.raises(ImportError) as e:
        _install_check.check_no_other_distribution()
    msg = str(e.value)
    assert "'torchlie' version 9.8.7" in msg
    assert "pip uninstall torchlie" in msg and "torchlie-groups" in msg


def test_missing_extension_is_reported(monkeypatch):
    monkeypatch.setitem(sys.modules, "torchlie._C", None)  # as if _C*.so did not exist
    with pytest.raises(ImportError, match=r"not built.*pip install -e \. --no-build-isolation"):
        _install_check.check_extension()


def test_unloadable_extension_is_reported(monkeypatch):
    real = importlib.import_module

    def fake(name, *args, **kwargs):
        if name == "torchlie._C":
            raise ImportError("_C.so: undefined symbol: _ZN3c10fake")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", fake)
    with pytest.raises(ImportError, match=r"could not be loaded.*undefined symbol.*--no-build-isolation"):
        _install_check.check_extension()


def _import_in_subprocess(prelude="", env_path=None):
    env = dict(os.environ)
    if env_path is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(env_path), env.get("PYTHONPATH")]))
    code = prelude + "import torchlie\n"
    return subprocess.run([sys.executable, "-c", code], cwd=str(ROOT.parent), env=env, capture_output=True,
                          text=True, timeout=120)


def test_import_torchlie_runs_the_checks(tmp_path):
    """``import torchlie`` itself refuses both broken installs (fresh interpreters)."""
    site = os.path.dirname(os.path.dirname(torchlie.__file__))
    proc = _import_in_subprocess(f"import sys; sys.path.insert(0, {site!r})\n",
                                 env_path=_fake_other_distribution(tmp_path, "0.0.9"))
    assert proc.returncode != 0 and "ImportError" in proc.stderr
    assert "'torchlie' version 0.0.9" in proc.stderr and "pip uninstall torchlie" in proc.stderr
    proc = _import_in_subprocess(f"import sys; sys.path.insert(0, {site!r}); sys.modules['torchlie._C'] = None\n")
    assert proc.returncode != 0 and "ImportError" in proc.stderr
    assert "not built" in proc.stderr and "pip install -e . --no-build-isolation" in proc.stderr
