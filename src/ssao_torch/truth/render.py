"""``ssao-torch render``: depth maps (and ray-traced reference AO) of a mesh from camera poses.

For users who start from meshes: each view is rendered by ray casting
(:func:`ssao_torch.truth.scenes.render_depth`) and written as ``view_NNN.<depth format>`` with a
sidecar ``view_NNN.json`` (``fx``, ``fy``, ``cx``, ``cy`` and the ``pose``), which is exactly
what ``ssao-torch run`` reads. With ``--reference`` the ray-traced ambient visibility of
CONVENTIONS.md (:func:`ssao_torch.truth.reference.ray_traced_ao`: cosine-weighted binary
visibility within ``--radius``) goes to ``reference/view_NNN.<format>``, the same name that
``ssao-torch run --out ao`` gives its output, so the two folders compare file by file.

Poses: ``--poses FILE.json`` holds a list of 4 x 4 camera-to-world matrices (OpenCV camera
axes: x right, y down, z forward), or ``{"poses": [...]}``; ``--orbit N`` places N cameras
evenly around the mesh's bounding-box centre at ``--elevation`` degrees, far enough to see
its bounding sphere (:func:`orbit_poses`). Views whose files all exist are skipped unless
``--overwrite``; every file is written atomically.

Every option, the mesh file, the poses and the writability of the output folders are
checked before the first view is rendered: a bad one is a usage error (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any
from .._extras import require

__all__ = ["orbit_poses", "read_poses", "check_mesh_file", "add_arguments", "main"]

#: how far a pose's rotation may be from orthonormal (max abs entry of R^T R - I)
_ROTATION_TOLERANCE = 1e-6


def orbit_poses(centre: Any, radius: float, count: int, *, fov_degrees: float, elevation_degrees: float = 30.0,
                up: Any = (0.0, 0.0, 1.0)) -> list[Any]:
    """``count`` camera-to-world poses on a circle around ``centre``, all looking at it.

    The eye sits at distance ``radius / sin(fov / 2)`` (a sphere of ``radius`` just fits the
    field of view ``fov_degrees``), at ``elevation_degrees`` above the plane normal to ``up``.

    Returns:
        ``count`` arrays ``(4, 4)`` float64 (:func:`ssao_torch.truth.scenes.look_at`).

    Example:
        >>> poses = orbit_poses((0, 0, 0), 1.0, 4, fov_degrees=60.0, elevation_degrees=0.0)
        >>> [p[:2, 3].round(6).tolist() for p in poses]
        [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0], [-0.0, -2.0]]
    """
    import numpy as np

    from .scenes import look_at

    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be finite and > 0, got {radius}")
    if not -90.0 < elevation_degrees < 90.0:
        raise ValueError(f"elevation_degrees must be in (-90, 90), got {elevation_degrees}")
    if not 0.0 < fov_degrees < 180.0:
        raise ValueError(f"fov_degrees must be in (0, 180), got {fov_degrees}")
    centre = np.asarray(centre, dtype=np.float64)
    z = np.asarray(up, dtype=np.float64)
    if not (z.shape == (3,) and np.isfinite(z).all() and np.linalg.norm(z) > 0):
        raise ValueError(f"up must be a finite non-zero 3-vector, got {z.tolist()}")
    z = z / np.linalg.norm(z)
    a = np.array([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x = a - (a @ z) * z  # azimuth 0: world x (or y), made normal to up
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    distance = radius / math.sin(math.radians(fov_degrees) / 2.0)
    el = math.radians(elevation_degrees)
    poses = []
    for k in range(count):
        az = 2.0 * math.pi * k / count
        direction = math.cos(el) * (math.cos(az) * x + math.sin(az) * y) + math.sin(el) * z
        poses.append(look_at(centre + distance * direction, centre, up=z))
    return poses


def read_poses(path: str | Path) -> list[Any]:
    """Camera-to-world poses from JSON: a list of 4 x 4 matrices, or ``{"poses": [...]}``.

    Raises:
        ValueError: not a regular file, unreadable JSON, no poses, a pose not 4 x 4 and
            finite with last row ``[0, 0, 0, 1]``, a rotation block that is not a rotation
            (orthonormal with determinant +1, within round-off: an all-zero or scaled
            block would render an empty or distorted view).
    """
    import numpy as np

    from ..batch.io import DepthFileError, check_regular_file

    try:
        check_regular_file(path)
    except DepthFileError as err:
        raise ValueError(f"--poses {err}") from err
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read poses from {path} ({type(err).__name__}: {err})") from err
    if isinstance(data, dict):
        data = data.get("poses")
    if not isinstance(data, list) or not data:
        raise ValueError(f"{path} must hold a non-empty list of 4 x 4 matrices (or {{'poses': [...]}})")
    poses = []
    for i, entry in enumerate(data):
        try:
            pose = np.array(entry, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: pose {i} must be a 4 x 4 matrix of numbers ({err})") from err
        if pose.shape != (4, 4) or not np.isfinite(pose).all() or not np.allclose(pose[3], (0, 0, 0, 1)):
            raise ValueError(f"{path}: pose {i} must be a finite 4 x 4 matrix with last row [0, 0, 0, 1], "
                             f"got {pose.tolist()}")
        R = pose[:3, :3]
        error = float(np.abs(R.T @ R - np.eye(3)).max())
        if error > _ROTATION_TOLERANCE or np.linalg.det(R) < 0:
            raise ValueError(f"{path}: pose {i}'s 3 x 3 rotation must be orthonormal with determinant +1 "
                             f"(max |R^T R - I| = {error:.3g}, det = {np.linalg.det(R):.3g}), got {R.tolist()}")
        poses.append(pose)
    return poses


def check_mesh_file(path: str | Path) -> None:
    """Raise ValueError naming ``path`` unless it is a regular file that looks complete.

    A binary STL must be exactly ``84 + 50 N`` bytes for the ``N`` triangles its header
    gives (the STL format, 3D Systems 1989), so a truncated one is named as such rather
    than reported through a reader's fallback (trimesh then tries to read it as text).
    """
    import stat

    path = Path(path)
    try:
        mode = path.stat().st_mode
    except OSError as err:
        raise ValueError(f"mesh file {path}: cannot read ({type(err).__name__}: {err.strerror or err})") from err
    if not stat.S_ISREG(mode):
        raise ValueError(f"mesh file {path} is not a regular file")
    if path.suffix.lower() != ".stl":
        return
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(84)
    if head[:5].lower() == b"solid" and b"\0" not in head[:80]:
        return  # ASCII STL: the reader checks its syntax
    if len(head) < 84:
        raise ValueError(f"mesh file {path} is a truncated binary STL: {size} bytes, shorter than the 84-byte header")
    count = int.from_bytes(head[80:84], "little")
    if size != 84 + 50 * count:
        raise ValueError(f"mesh file {path} is a truncated or damaged binary STL: its header gives {count} "
                         f"triangles ({84 + 50 * count} bytes), the file has {size} bytes")


def _read_mesh(path: Path) -> Any:
    """:func:`ssao_torch.truth.scenes.load_mesh` after :func:`check_mesh_file`, every failure a
    ValueError naming the file."""
    from .scenes import load_mesh

    check_mesh_file(path)
    try:
        return load_mesh(path)
    except ValueError as err:
        if isinstance(err.__cause__, ImportError):  # a reader's optional fallback, not the real problem
            raise ValueError(f"mesh file {path} cannot be read: truncated or not a mesh trimesh reads "
                             f"(its fallback reader failed: {err.__cause__})") from err
        raise


def _vector(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}") from err
    return x, y, z


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..batch.io import DEPTH_FORMATS, OUTPUT_FORMATS
    from ..cli.checks import folder_name, positive_float, positive_int

    parser.add_argument("mesh", type=Path, help="mesh file (OBJ, PLY, STL, GLB, OFF, ...)")
    parser.add_argument("--out", required=True, type=folder_name, help="output folder (created if missing)")
    views = parser.add_mutually_exclusive_group(required=True)
    views.add_argument("--poses", type=Path, help="JSON list of 4x4 camera-to-world matrices (OpenCV axes)")
    views.add_argument("--orbit", type=positive_int, metavar="N", help="N views evenly around the mesh")
    parser.add_argument("--elevation", type=float, default=30.0, help="orbit elevation in degrees (default 30)")
    parser.add_argument("--up", type=_vector, default=(0.0, 0.0, 1.0), metavar="X,Y,Z",
                        help="world up axis of the orbit (default 0,0,1)")
    parser.add_argument("--width", type=positive_int, default=320, help="image width in pixels (default 320)")
    parser.add_argument("--height", type=positive_int, default=240, help="image height in pixels (default 240)")
    parser.add_argument("--fov", type=float, default=60.0, help="horizontal field of view, degrees (default 60)")
    parser.add_argument("--depth-format", choices=tuple(DEPTH_FORMATS), default="npy",
                        help="depth map files: npy, tiff or exr (float32, 0 = background)")
    parser.add_argument("--reference", action="store_true", help="also ray-traced reference AO in OUT/reference")
    parser.add_argument("--radius", type=positive_float, help="AO radius in scene units (needed with --reference)")
    parser.add_argument("--rays", type=positive_int, default=256, help="reference rays per pixel (default 256)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reference rays")
    parser.add_argument("--format", dest="fmt", choices=tuple(OUTPUT_FORMATS), default="png16",
                        help="reference AO files (default png16)")
    parser.add_argument("--overwrite", action="store_true", help="re-render views whose files exist")


def main(args: argparse.Namespace) -> int:
    import numpy as np
    import torch
    tqdm = require("tqdm", "truth").tqdm

    from ..camera import intrinsics_from_fov
    from ..cli.checks import folder_problem

    def usage(message: str) -> int:
        print(f"ssao-torch render: error: {message}", file=sys.stderr)
        return 2

    if args.width < 1 or args.height < 1:
        return usage(f"--width and --height must be >= 1, got {args.width} x {args.height}")
    if not 0 < args.fov < 180:
        return usage(f"--fov must be in (0, 180) degrees, got {args.fov}")
    if args.reference and (args.radius is None or not args.radius > 0):
        return usage(f"--reference needs --radius > 0 (scene units), got {args.radius}")
    if not (math.isfinite(args.elevation) and -90 < args.elevation < 90):
        return usage(f"--elevation must be in (-90, 90) degrees, got {args.elevation}")
    try:
        mesh = _read_mesh(args.mesh)
        K = intrinsics_from_fov(args.fov, args.height, args.width, dtype=torch.float64).numpy()  # (3, 3)
        if not (np.abs(K).max() < np.finfo(np.float32).max and K[0, 0] > 0):
            raise ValueError(f"--fov {args.fov} gives a focal length of {K[0, 0]:g} pixels, not finite in float32")
        if args.poses is not None:
            poses = read_poses(args.poses)
        else:
            vertical = 2.0 * math.degrees(math.atan(args.height / args.width * math.tan(math.radians(args.fov) / 2)))
            lo, hi = mesh.bounds
            poses = orbit_poses((lo + hi) / 2.0, float(np.linalg.norm(hi - lo)) / 2.0, args.orbit,
                                fov_degrees=min(args.fov, vertical), elevation_degrees=args.elevation, up=args.up)
    except (ValueError, OSError) as err:
        return usage(str(err))
    for folder, option in ((args.out, "--out"), (args.out / "reference", "--out/reference")):
        if option == "--out" or args.reference:
            problem = folder_problem(folder, option)
            if problem:
                return usage(problem)
    blocked = _not_regular([p for i in range(len(poses)) for p in _view_paths(f"view_{i:03d}", args)])
    if blocked:
        return usage(f"not a regular file at an output name, not touched: {', '.join(map(str, blocked))}")

    done = skipped = 0
    try:
        for i, pose in enumerate(tqdm(poses, desc="ssao-torch render", unit="view", file=sys.stderr)):
            if _render_view(mesh, K, pose, f"view_{i:03d}", args):
                done += 1
            else:
                skipped += 1
    except KeyboardInterrupt:
        print(f"interrupted: {done} views rendered, {skipped} skipped; run the same command again to resume")
        return 130
    print(f"{done} views rendered, {skipped} skipped (complete), in {args.out}")
    return 0


def _view_paths(name: str, args: argparse.Namespace) -> list[Path]:
    """A view's files: depth map, sidecar, and (with --reference) the reference AO."""
    from ..batch.io import DEPTH_FORMATS, OUTPUT_FORMATS

    paths = [args.out / (name + DEPTH_FORMATS[args.depth_format]), args.out / f"{name}.json"]
    if args.reference:
        paths.append(args.out / "reference" / (name + OUTPUT_FORMATS[args.fmt]))
    return paths


def _not_regular(paths: list[Path]) -> list[Path]:
    """The paths that exist as something other than a regular file (a folder, a FIFO, a link)."""
    import stat

    found = []
    for path in paths:
        try:
            if not stat.S_ISREG(path.lstat().st_mode):
                found.append(path)
        except FileNotFoundError:
            pass
    return found


def _complete(paths: list[Path], args: argparse.Namespace) -> bool:
    """Whether a view's files are all there and complete: regular files, the depth map and the
    reference decoding to ``height x width``, the sidecar readable. A 0-byte, truncated or
    missing file, or a folder at one of the names, means the view is rendered again."""
    from ..batch.io import DepthFileError, read_depth, read_sidecar, read_visibility

    try:
        if read_depth(paths[0]).shape != (args.height, args.width):
            return False
        read_sidecar(paths[1])
        if len(paths) > 2:
            from ..batch.io import check_regular_file

            check_regular_file(paths[2])
            if read_visibility(paths[2]).shape != (args.height, args.width):
                return False
    except (DepthFileError, OSError, ValueError):
        return False
    except Exception:  # a decoder's own error on a damaged file
        return False
    return True


def _render_view(mesh: Any, K: Any, pose: Any, name: str, args: argparse.Namespace) -> bool:
    """Render and write one view's files; False = skipped (they are all complete, :func:`_complete`)."""
    import numpy as np
    tqdm = require("tqdm", "truth").tqdm

    from ..batch.io import write_depth, write_sidecar, write_visibility
    from .reference import ray_traced_ao
    from .scenes import render_depth

    paths = _view_paths(name, args)
    depth_path = paths[0]
    if not args.overwrite and _complete(paths, args):
        return False
    depth = render_depth(mesh, K, args.height, args.width, pose=pose)[0, 0].numpy()  # (H, W)
    if not (depth > 0).any():
        tqdm.write(f"{depth_path}: the camera sees no surface (all background)", file=sys.stderr)
    if args.reference:
        vis = ray_traced_ao(mesh, K, args.height, args.width, args.radius, rays=args.rays, pose=pose,
                            seed=args.seed)
        write_visibility(vis[0, 0].numpy(), paths[2], args.fmt)
    write_sidecar(K, paths[1], pose=np.asarray(pose).tolist(), width=args.width, height=args.height)
    write_depth(depth, depth_path, args.depth_format)
    return True
