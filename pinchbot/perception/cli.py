"""Sub-commands of perception: ``perceive`` (recorded frames -> cloud), ``calibrate`` (ChArUco ->
rig extrinsics) and ``view`` (a Rerun .rrd of an episode or a recording, and PNG renders)."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "perceive",
        help="fuse recorded RGB-D frames into a 2048-point clay cloud (.ply / .npy)",
        description="Replay a recorded-frames folder (see docs/perception.md: frames.json, rig.yaml and "
        "per-observation PNGs) through the fusion pipeline: deproject, transform, crop by box and colour, "
        "remove outliers, ICP the wrist cloud onto the fixed cameras', downsample to exactly N points.",
    )
    p.add_argument("frames_dir", help="recorded-frames folder")
    p.add_argument("--rig", help="rig file (default: the rig.yaml saved with the recording)")
    p.add_argument(
        "--out", required=True, help="output cloud, .ply or .npy (with --all: a suffix _K per observation)"
    )
    p.add_argument("--index", type=int, default=0, help="which observation (default 0)")
    p.add_argument("--all", action="store_true", help="every observation of the recording")
    p.add_argument("--n-points", type=int, default=2048, help="points in the cloud (default 2048)")
    p.add_argument("--seed", type=int, default=0, help="downsampling seed (default 0)")
    p.set_defaults(func=_perceive)

    c = sub.add_parser(
        "calibrate",
        help="estimate a fixed camera's extrinsics from ChArUco board images; write them into the rig",
        description="Detect a ChArUco board (OpenCV aruco) in images from one fixed camera, solve the "
        "board's pose with the rig's intrinsics, and write T_base_cam = T_base_board @ inv(T_cam_board) into "
        "the rig file. The board lies face up on the stage, centred, its x along the robot's x "
        "(see docs/perception.md).",
    )
    c.add_argument("images", nargs="+", help="images (PNG/JPG) of the board from this camera")
    c.add_argument("--rig", required=True, help="rig file to update")
    c.add_argument("--camera", required=True, help="name of the fixed camera in the rig")
    c.add_argument("--out", help="write the updated rig here instead of over --rig")
    c.add_argument("--board", default="7x5", help="squares across x down (default 7x5)")
    c.add_argument("--square-mm", type=float, default=30.0, help="square size [mm] (default 30)")
    c.add_argument("--marker-mm", type=float, default=22.0, help="marker size [mm] (default 22)")
    c.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (default DICT_5X5_100)")
    c.add_argument("--board-lift-mm", type=float, default=0.0, help="board surface above the stage top [mm]")
    c.set_defaults(func=_needs_extra(_calibrate))


def _write_cloud(cloud, path: Path) -> None:
    import os
    import tempfile

    import numpy as np

    from pinchbot.utils.io import atomic_write_bytes, default_mode

    if path.suffix == ".npy":
        import io

        buf = io.BytesIO()
        np.save(buf, cloud)
        atomic_write_bytes(path, buf.getvalue())
    elif path.suffix == ".ply":
        import open3d as o3d

        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".ply")
        os.close(fd)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud, dtype=np.float64)))
        if not o3d.io.write_point_cloud(tmp, pcd):
            os.unlink(tmp)
            raise ValueError(f"{path}: could not write the point cloud")
        os.chmod(tmp, default_mode(is_dir=False))  # mkstemp's 0600 -> the usual 0644
        os.replace(tmp, path)
    else:
        raise ValueError(f"{path}: --out must end in .ply or .npy")


def _needs_extra(fn):
    """Run a command; a missing optional extra becomes one clear error line (exit 2), not a traceback."""

    def run(args):
        try:
            return fn(args)
        except ImportError as e:
            raise ValueError(str(e)) from None

    return run


def _load_image(path):
    import numpy as np
    from PIL import Image, UnidentifiedImageError

    if not Path(path).exists():
        raise FileNotFoundError(f"{path}: no such image")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"))
    except UnidentifiedImageError:
        raise ValueError(f"{path}: not an image file") from None


def _perceive(args) -> int:
    from pinchbot.perception.pipeline import fuse_printing_warnings
    from pinchbot.perception.recording import Recording
    from pinchbot.perception.rig import load_rig

    rec = Recording(args.frames_dir)
    rig = load_rig(args.rig) if args.rig else rec.rig
    if rig is None:
        raise ValueError(f"{args.frames_dir}: the recording has no rig.yaml; pass --rig RIG.yaml")
    out = Path(args.out)
    if out.suffix not in (".ply", ".npy"):
        raise ValueError(f"{out}: --out must end in .ply or .npy")
    indices = range(len(rec)) if args.all else [args.index]
    for k in indices:
        fusion = fuse_printing_warnings(rec.frames(k), rig, args.n_points, args.seed)
        path = out.with_name(f"{out.stem}_{k:06d}{out.suffix}") if args.all else out
        _write_cloud(fusion.cloud, path)
        icp = (
            ""
            if fusion.icp is None
            else f", wrist ICP {fusion.icp.shift_m * 1000:.1f} mm / {fusion.icp.angle_deg:.2f} deg"
        )
        print(f"observation {k}: {len(fusion.cloud)} points from {', '.join(fusion.cameras)}{icp} -> {path}")
    return 0


def _calibrate(args) -> int:
    if not 0.0 <= args.board_lift_mm <= 500.0:  # the board lies on the stage top or on a spacer above it
        raise ValueError(
            f"--board-lift-mm must be within 0-500 mm above the stage top, got {args.board_lift_mm}"
        )
    import numpy as np

    from pinchbot.perception.calibration import BoardSpec, board_on_stage, calibrate_fixed_camera
    from pinchbot.perception.pipeline import rotation_angle_deg
    from pinchbot.perception.rig import load_rig, save_rig

    rig = load_rig(args.rig)
    spec = rig.camera(args.camera)
    if spec.mount != "fixed":
        raise ValueError(
            f"camera {spec.name!r} is a wrist camera; calibrate takes a fixed camera "
            "(hand-eye calibration is not covered)"
        )
    try:
        sx, sy = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise ValueError(f"--board must look like 7x5, got {args.board!r}") from None
    board = BoardSpec(sx, sy, args.square_mm / 1000, args.marker_mm / 1000, args.dictionary)
    images = [_load_image(p) for p in args.images]
    for p, img in zip(args.images, images):
        if img.shape[:2] != (spec.height, spec.width):
            raise ValueError(
                f"{p}: image is {img.shape[1]}x{img.shape[0]}, "
                f"camera {spec.name!r} is {spec.width}x{spec.height}"
            )
    T_new, report = calibrate_fixed_camera(
        images, spec.K, board, board_on_stage(board, args.board_lift_mm / 1000)
    )
    for p, r in zip(args.images, report):
        found = f"{r['corners']} corners, {r['rms_px']:.2f} px RMS" if r["corners"] else "board not found"
        print(f"{p}: {found}")
    E = np.linalg.inv(spec.T_base_cam) @ T_new
    print(
        f"camera {spec.name!r}: moved {np.linalg.norm(E[:3, 3]) * 1000:.1f} mm, "
        f"{rotation_angle_deg(E):.2f} deg from the old pose"
    )
    spec.T_base_cam = T_new
    out = save_rig(rig, args.out or args.rig)
    print(f"wrote {out}")
    return 0
