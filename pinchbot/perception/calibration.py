"""Extrinsic calibration of a fixed camera from images of a ChArUco board (OpenCV's aruco module).

The board lies at a known pose in the robot base frame (by default flat on the stage, centred on
the stage centre, its x along the base x axis). In each image the ChArUco corners are detected and
the board's pose in the camera frame is solved (``solvePnP``, with the rig's intrinsics); then
``T_base_cam = T_base_board @ inv(T_cam_board)``, averaged over the images.

Board coordinates (OpenCV): origin at the board's top-left corner, x along the rows of squares,
y down the columns, z into the board. Needs ``opencv-contrib-python-headless`` (the
``[calibration]`` extra).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M, pose_matrix

INSTALL_HINT = "pip install 'pinchbot[calibration]'"


def _cv2():
    try:
        import cv2
        import cv2.aruco  # noqa: F401
    except ImportError:
        raise ImportError(f"ChArUco calibration needs OpenCV with aruco: {INSTALL_HINT}") from None
    return cv2


@dataclass
class BoardSpec:
    """A ChArUco board: squares_x by squares_y squares of square_m, markers of marker_m [m], from
    the OpenCV dictionary ``dictionary`` (e.g. DICT_5X5_100)."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(f"board needs at least 3x3 squares, got {self.squares_x}x{self.squares_y}")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(
                f"board markers ({self.marker_m} m) must be smaller than the squares ({self.square_m} m)"
            )

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def board(self):
        cv2 = _cv2()
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100, DICT_4X4_50)")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def image(self, px_per_m: float = 4000.0) -> np.ndarray:
        """The board as a grey image (H, W) uint8 at ``px_per_m`` (for printing or rendering)."""
        w, h = self.size_m
        return self.board().generateImage((int(round(w * px_per_m)), int(round(h * px_per_m))), marginSize=0)


def board_on_stage(board: BoardSpec, lift_m: float = 0.0) -> np.ndarray:
    """4x4 board-to-base pose of a board lying face up on the stage, centred, x along base x
    (board y = base -y, board z = base -z), its surface ``lift_m`` above the stage top."""
    w, h = board.size_m
    origin = (STAGE_CENTER_XY_M[0] - w / 2, STAGE_CENTER_XY_M[1] + h / 2, STAGE_TOP_Z_M + lift_m)
    return pose_matrix(origin, np.diag([1.0, -1.0, -1.0]))


def board_pose_in_camera(gray: np.ndarray, K: np.ndarray, board: BoardSpec, min_corners: int = 6):
    """Detect the board in a grey or RGB image -> (T_cam_board 4x4, number of corners, RMS reprojection
    error [px]), or None when fewer than ``min_corners`` ChArUco corners are found."""
    cv2 = _cv2()
    img = np.asarray(gray)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    b = board.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(b).detectBoard(img)
    if ids is None or len(ids) < min_corners:
        return None
    obj, pix = b.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, pix, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pix.reshape(-1, 2)) ** 2, axis=1))))
    T = pose_matrix(tvec.ravel(), cv2.Rodrigues(rvec)[0])
    return T, int(len(ids)), rms


def average_poses(poses: list[np.ndarray]) -> np.ndarray:
    """Mean of 4x4 rigid poses: mean translation, rotation = the mean rotation matrix projected onto SO(3)."""
    Ts = np.asarray(poses)
    U, _, Vt = np.linalg.svd(Ts[:, :3, :3].mean(axis=0))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return pose_matrix(Ts[:, :3, 3].mean(axis=0), R)


def calibrate_fixed_camera(
    images: list[np.ndarray], K: np.ndarray, board: BoardSpec, T_base_board: np.ndarray
):
    """Camera-to-base pose (4x4) of a fixed camera from images of the board at ``T_base_board``.

    Returns (T_base_cam, report) where report lists per image the corners found and the RMS
    reprojection error [px]. A ValueError if the board is found in none of the images.
    """
    poses, report = [], []
    for i, img in enumerate(images):
        found = board_pose_in_camera(img, K, board)
        report.append(
            {
                "image": i,
                "corners": 0 if found is None else found[1],
                "rms_px": None if found is None else found[2],
            }
        )
        if found is not None:
            poses.append(T_base_board @ np.linalg.inv(found[0]))
    if not poses:
        raise ValueError(
            f"the ChArUco board ({board.squares_x}x{board.squares_y}, {board.dictionary}) was found in "
            f"none of the {len(images)} image(s)"
        )
    return average_poses(poses), report


def render_board_view(
    board: BoardSpec,
    T_base_board: np.ndarray,
    T_base_cam: np.ndarray,
    K: np.ndarray,
    size=(640, 480),
    background=90,
) -> np.ndarray:
    """A simulated grey image (H, W) uint8 of the board seen by a pinhole camera (for tests and dry runs)."""
    cv2 = _cv2()
    px_per_m = 4000.0
    src = board.image(px_per_m)
    T_cam_board = np.linalg.inv(T_base_cam) @ T_base_board
    # Board pixel (u, v) -> board point (u, v, 0) / px_per_m -> image: a homography.
    H = K @ np.column_stack(
        [T_cam_board[:3, 0] / px_per_m, T_cam_board[:3, 1] / px_per_m, T_cam_board[:3, 3]]
    )
    out = cv2.warpPerspective(
        src, H, size, flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT, borderValue=background
    )
    mask = cv2.warpPerspective(np.full_like(src, 255), H, size, flags=cv2.INTER_NEAREST, borderValue=0)
    return np.where(mask > 0, out, np.uint8(background)).astype(np.uint8)
