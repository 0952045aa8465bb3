"""The built extension zips: their contents, and the Linux zip installed into the bpy module.

The install runs in a subprocess of the Blender venv's Python, because Blender reads its user
directories (BLENDER_USER_RESOURCES, BLENDER_USER_EXTENSIONS) when bpy is first imported and
this process imported bpy long ago. Inside, every module of the venv that Blender's own Python
would not have (scipy, scikit-learn, ... everything outside bpy's dependencies) is hidden, so
the engine can only run on the wheels the zip brought.

Extra Blender Pythons can be checked too: CFR_EXTRA_BPY_PYTHONS="/path/python3.13 ..." (each a
venv holding a bpy module, e.g. bpy 5.1 on Python 3.13 for the Python 3.13 zip).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_build_script():
    spec = importlib.util.spec_from_file_location("build_extension",
                                                  ROOT / "scripts" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up by name
    spec.loader.exec_module(mod)
    return mod


be = _load_build_script()


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[tuple[str, str], object]:
    """Every platform and Python variant, built from this checkout into a temporary dir.

    Wheels come from .cache/wheels (downloaded once); a build then takes a few seconds.
    """
    out = tmp_path_factory.mktemp("dist")
    return {(r.platform, r.python): r for r in be.build(out_dir=out)}


def test_every_platform_and_python_has_its_zip(built):
    assert set(built) == {(p, py) for p in be.PLATFORMS for py in be.VARIANTS}


@pytest.mark.parametrize("platform", list(be.PLATFORMS))
@pytest.mark.parametrize("python", list(be.VARIANTS))
def test_zip_holds_its_wheels_and_nothing_stray(built, platform, python):
    result = built[(platform, python)]
    with zipfile.ZipFile(result.zip_path) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    wheels = [be.Wheel.parse(n.removeprefix("wheels/")) for n in names if n.endswith(".whl")]
    bundled = {w.name for w in wheels}
    # every requested wheel, each dependency they declare, and never numpy
    assert {name for name, _ in be.read_requirements()} <= bundled
    assert "numpy" not in bundled
    assert len(bundled) == len(wheels), "one wheel per distribution"
    with zipfile.ZipFile(result.zip_path) as zf:
        for w in wheels:
            assert w.fits_platform(platform), w.filename
            assert w.fits_python(python), w.filename
            with zf.open("wheels/" + w.filename) as fh:
                assert be.wheel_dependencies(fh) <= bundled | {"numpy"}, w.filename
    # the compiled ones really are for this platform's OS
    tag = {"linux": "manylinux", "windows": "win_", "macos": "macosx_"}[platform.split("-")[0]]
    for name in ("scipy", "scikit_learn", "cholespy"):
        (w,) = [w for w in wheels if w.name == name]
        assert tag in w.platform, w.filename
    # manifest written for this platform and its Blender range
    assert manifest["platforms"] == [platform]
    assert sorted(Path(p).name for p in manifest["wheels"]) == sorted(w.filename for w in wheels)
    v = be.VARIANTS[python]
    assert (manifest["blender_version_min"], manifest["blender_version_max"]) == (
        v.version_min, v.version_max)
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "files" in manifest["permissions"]
    # the add-on code and nothing else
    assert "__init__.py" in names and "engine/geodesic.py" in names
    assert "blender/__init__.py" in names
    stray = [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".pyo"))
             or n.startswith(("tests/", ".")) or "/." in n or Path(n).name.startswith("test_")]
    assert stray == []
    assert be.check_zip(result.zip_path, platform, python,
                        sorted((w.name, w.version) for w in wheels)) == []


def test_check_zip_catches_a_missing_wheel_and_numpy(built, tmp_path):
    """The zip check is what stands between a silently dropped wheel and a user: make it fail."""
    good = built[("windows-x64", "3.11")].zip_path
    bad = tmp_path / good.name
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            if "scipy-" in item.filename:
                continue  # drop scipy, as --split-platforms was seen to do
            dst.writestr(item, src.read(item))
        dst.writestr("wheels/numpy-1.26.4-cp311-cp311-win_amd64.whl", b"")
        dst.writestr("engine/__pycache__/mesh.cpython-311.pyc", b"")
    problems = be.check_zip(bad, "windows-x64", "3.11", be.read_requirements())
    text = "\n".join(problems)
    assert "scipy==" in text and "numpy" in text and "__pycache__" in text


# Runs inside the fresh Blender process: isolate, install, enable, compute, report as JSON.
INSTALL_SCRIPT = r'''
import importlib, importlib.abc, importlib.machinery, importlib.metadata as md
import json, os, re, site, sys

zip_path = sys.argv[1]
user = os.path.realpath(os.environ["BLENDER_USER_RESOURCES"])


def norm(name):
    return re.sub(r"[-_.]+", "_", name).lower()


# Blender's own Python holds bpy's dependencies (numpy, requests, ...) and nothing else.
own, todo = set(), ["bpy"]
while todo:
    dist = todo.pop()
    if norm(dist) in own:
        continue
    own.add(norm(dist))
    try:
        reqs = md.distribution(dist).requires or []
    except md.PackageNotFoundError:
        continue
    todo += [re.match(r"\s*([A-Za-z0-9_.\-]+)", r)[1] for r in reqs if "extra" not in r]
own_modules = {"bpy"} | {m for m, dists in md.packages_distributions().items()
                         if any(norm(d) in own for d in dists)}
venv_sites = {os.path.realpath(p) for p in site.getsitepackages()}


class HideTheVenv(importlib.abc.MetaPathFinder):
    """Top-level imports may come from anywhere except the venv, unless Blender has them too."""

    def find_spec(self, name, path, target=None):
        if path is not None or name in own_modules:
            return None
        outside = [p for p in sys.path if os.path.realpath(p) not in venv_sites]
        spec = importlib.machinery.PathFinder.find_spec(name, outside)
        if spec is None and importlib.machinery.PathFinder.find_spec(name) is not None:
            raise ModuleNotFoundError(f"No module named {name!r} (the venv's copy is hidden)",
                                      name=name)
        return spec


sys.meta_path.insert(0, HideTheVenv())

import bpy
import numpy as np

bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                         enable_on_install=True)
pkg = "bl_ext.user_default.cfr_addon"
enabled = pkg in bpy.context.preferences.addons
geodesic = importlib.import_module(pkg + ".engine.geodesic")
shapes = importlib.import_module(pkg + ".engine.shapes")
linsolve = importlib.import_module(pkg + ".engine.linsolve")
from scipy.spatial import cKDTree
from sklearn.decomposition import PCA

# every module must import under bl_ext.* (relative imports only) on the bundled wheels
import pkgutil
addon = importlib.import_module(pkg)
import_errors = {}
for info in pkgutil.walk_packages(addon.__path__, pkg + "."):
    try:
        importlib.import_module(info.name)
    except Exception as ex:
        import_errors[info.name] = f"{type(ex).__name__}: {ex}"

r = 50.0
sphere = shapes.icosphere(3, radius=r)
heat = geodesic.HeatGeodesics(sphere)
d = heat.distance(0)
v = sphere.vertices
exact = r * np.arccos(np.clip(v @ v[0] / r**2, -1.0, 1.0))
stretched = v * np.array([3.0, 1.0, 0.5])
pca = PCA(n_components=3).fit(stretched)
nn, _ = cKDTree(v).query(v, k=2)
mods = ("scipy", "sklearn", "cholespy", "joblib", "threadpoolctl")
print("RESULT " + json.dumps({
    "blender": list(bpy.app.version),
    "python": list(sys.version_info[:2]),
    "enabled": enabled,
    "user": user,
    "engine_file": geodesic.__file__,
    "import_errors": import_errors,
    "n_modules": sum(1 for _ in pkgutil.walk_packages(addon.__path__, pkg + ".")),
    "modules": {m: importlib.import_module(m).__file__ for m in mods},
    "backend": linsolve.backend_name(),
    "heat_max_rel_err": float(np.max(np.abs(d - exact)) / (np.pi * r)),
    "pca_axis0": pca.components_[0].tolist(),
    "pca_ratio": pca.explained_variance_ratio_.tolist(),
    "nn_over_edge": float(np.median(nn[:, 1]) / sphere.mean_edge_length),
}))
'''


def _blender_pythons() -> list[str]:
    pys = [str(ROOT / ".venv-blender" / "bin" / "python")]
    pys += os.environ.get("CFR_EXTRA_BPY_PYTHONS", "").split()
    return pys


def _python_version(python: str) -> str:
    out = subprocess.run([python, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                         capture_output=True, text=True, check=True)
    return out.stdout.strip()


@pytest.mark.parametrize("python", _blender_pythons())
def test_linux_zip_installs_and_runs_on_its_own_wheels(built, python, tmp_path):
    if not Path(python).exists():
        pytest.skip(f"{python} does not exist")
    version = _python_version(python)
    zip_path = built[("linux-x64", version)].zip_path
    user = tmp_path / "user"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_", "PYTHON"))}
    env.update(BLENDER_USER_RESOURCES=str(user), BLENDER_USER_EXTENSIONS=str(user / "extensions"))
    proc = subprocess.run([python, "-I", "-c", INSTALL_SCRIPT, str(zip_path)], env=env,
                          capture_output=True, text=True, timeout=300)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads(lines[-1].removeprefix("RESULT "))

    assert res["python"] == [int(x) for x in version.split(".")]
    assert res["enabled"]
    ext_dir = (user / "extensions").resolve()
    site = ext_dir / ".local" / "lib" / f"python{version}" / "site-packages"
    assert Path(res["engine_file"]).resolve().is_relative_to(ext_dir / "user_default" / "cfr_addon")
    assert res["import_errors"] == {} and res["n_modules"] > 10
    for name, file in res["modules"].items():
        assert Path(file).resolve().is_relative_to(site), f"{name} loaded from {file}"
    assert res["backend"] == "cholmod"  # cholespy's CHOLMOD from the bundled wheel
    # heat-method distance on a 642-vertex sphere against the great-circle distance
    assert res["heat_max_rel_err"] < 0.05
    # PCA of an ellipsoid with semi-axes 3:1:0.5 finds x first, variances in that order
    assert abs(res["pca_axis0"][0]) > 0.99
    assert res["pca_ratio"][0] > res["pca_ratio"][1] > res["pca_ratio"][2]
    # nearest neighbours (scipy's KD-tree) sit about one edge apart
    assert 0.7 < res["nn_over_edge"] < 1.3
