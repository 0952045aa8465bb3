"""Headless command line of the craniofacial reconstruction extension.

    python scripts/cfr.py <command> [options]            (bpy module or plain Python)
    blender -b -P scripts/cfr.py -- <command> [options]  (a real Blender)

Commands:
  demo      build the geodesic network and the HF-GGR grid on the built-in synthetic face
            and write them (OBJ for viewing, JSON with every number)
  network   the same on a face or head mesh of your own (OBJ, millimetres by default)

Every command accepts --json PATH and writes its full result there.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cfr_addon.engine.geodesic import HeatGeodesics  # noqa: E402
from cfr_addon.engine.landmarks import Frame, prepare_face  # noqa: E402
from cfr_addon.engine.mesh import MeshError, TriMesh  # noqa: E402
from cfr_addon.engine.meshio import read_obj, write_obj  # noqa: E402
from cfr_addon.engine.network import geodesic_grid, geodesic_network  # noqa: E402
from cfr_addon.engine.shapes import face_surface  # noqa: E402

UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def script_args(argv: list[str]) -> list[str]:
    """Arguments after '--' when run inside Blender, else everything after the script."""
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def build_networks(mesh: TriMesh, args: argparse.Namespace, out: Path, label: str) -> dict:
    """Landmarks, network and grid on `mesh` (mm); writes OBJ files; returns the record."""
    t0 = time.perf_counter()
    setup = prepare_face(mesh, Frame.blender_front(), nose_tip=args.nose_tip,
                         crop_radius=args.crop_radius)
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver = HeatGeodesics(setup.mesh)
    t_factor = time.perf_counter() - t0
    t0 = time.perf_counter()
    net = geodesic_network(setup.mesh, setup.nose_tip, setup.mid_brow,
                           n_geodesics=args.geodesics, n_iso=args.iso, solver=solver)
    t_net = time.perf_counter() - t0
    t0 = time.perf_counter()
    grid = geodesic_grid(setup.mesh, setup.nose_tip, setup.frame, n_paths=args.paths,
                         n_steps=args.steps, solver=solver)
    t_grid = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "face.obj", setup.mesh, header=f"{label}\nface used (mm)")
    write_obj(out / "network.obj", polylines=net.polylines(),
              header="geodesic network (evaluation paper): geodesics then iso-geodesics, mm")
    write_obj(out / "grid.obj", polylines=grid.polylines(),
              header="HF-GGR geodesic grid: paths then rings, mm")
    return {
        "input": label,
        "face": {"n_vertices": setup.mesh.n_vertices, "n_faces": setup.mesh.n_faces,
                 "cropped_from_head": setup.cropped,
                 "nose_tip_mm": setup.nose_tip.xyz(setup.mesh)[0].tolist(),
                 "mid_brow_mm": setup.mid_brow.tolist()},
        "network": net.to_dict(),
        "grid": grid.to_dict() | {"targets": grid.targets.tolist()},
        "seconds": {"setup": t_setup, "factorise": t_factor, "network": t_net,
                    "grid": t_grid},
        "solver": solver.backend,
        "outputs": {k: str(out / f) for k, f in
                    (("face", "face.obj"), ("network", "network.obj"), ("grid", "grid.obj"))},
    }


def cmd_demo(args: argparse.Namespace) -> dict:
    mesh = face_surface(spacing=args.spacing)
    return build_networks(mesh, args, Path(args.out),
                          "built-in SYNTHETIC stylised face (engine.shapes.face_surface)")


def cmd_network(args: argparse.Namespace) -> dict:
    path = Path(args.mesh)
    if path.suffix.lower() != ".obj":
        raise MeshError(f"{path.name}: only OBJ files are read outside Blender; convert it "
                        "or run this command inside Blender.")
    mesh = read_obj(path)
    mesh = mesh.with_vertices(mesh.vertices * UNITS_TO_MM[args.units])
    return build_networks(mesh, args, Path(args.out), str(path))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cfr.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser, out: str) -> None:
        sp.add_argument("--out", default=out, help="output folder (default %(default)s)")
        sp.add_argument("--json", help="write the full result as JSON here")
        sp.add_argument("--geodesics", type=int, default=36, help="network geodesics m")
        sp.add_argument("--iso", type=int, default=20, help="network iso-geodesics n")
        sp.add_argument("--paths", type=int, default=40, help="HF-GGR grid paths")
        sp.add_argument("--steps", type=int, default=15, help="HF-GGR grid points per path")
        sp.add_argument("--crop-radius", type=float, default=None,
                        help="crop to this geodesic radius (mm) around the nose tip")
        sp.add_argument("--nose-tip", type=int, default=None,
                        help="vertex index of the nose tip (default: found automatically)")

    d = sub.add_parser("demo", help="networks on the built-in synthetic face")
    common(d, "out/demo")
    d.add_argument("--spacing", type=float, default=1.0, help="mesh spacing, mm")
    d.set_defaults(func=cmd_demo)
    n = sub.add_parser("network", help="networks on your own face or head mesh")
    n.add_argument("mesh", help="OBJ file")
    n.add_argument("--units", choices=sorted(UNITS_TO_MM), default="mm",
                   help="units of the file's coordinates (default mm)")
    common(n, "out/network")
    n.set_defaults(func=cmd_network)
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(script_args(argv))
    try:
        result = args.func(args)
    except (MeshError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    net, grid, sec = result["network"], result["grid"], result["seconds"]
    print(f"{result['input']}: {result['face']['n_vertices']} vertices")
    print(f"  network {net['shape'][0]} x {net['shape'][1]} (d_min {net['d_min_mm']:.1f} mm), "
          f"grid {grid['shape'][0]} x {grid['shape'][1]} (d_min {grid['d_min_mm']:.1f} mm)")
    print(f"  time: factorise {sec['factorise']:.2f} s, network {sec['network']:.2f} s, "
          f"grid {sec['grid']:.2f} s ({result['solver']})")
    for k, v in result["outputs"].items():
        print(f"  {k}: {v}")
    if args.json:
        print(f"  json: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
