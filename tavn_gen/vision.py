"""Camera images of the AprilTag target and its detection (OpenCV), for the goal pose.

The paper's "black-box" detector gives the target position p_T^C and orientation in
the camera frame.  Here it is a real one: the tag (AprilTag 36h11, a black square of
``size`` metres on a white wall patch) is rendered into the VI-Sensor image by the
exact homography of the pinhole camera (docs/design.md §3), with sensor noise, then detected
with ``cv2.aruco.ArucoDetector`` (sub-pixel corners) and located with
``cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)``.  A tag clipped by the image border, too
small, or behind the camera gives no detection (``None``).

Frames: the tag frame is OpenCV's marker frame, x right, y up, z out of the tag face
(towards the viewer); its centre is the target point of eq. 4.d.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .config import Config
from .goal import goal_pose, goal_state, target_from_detection

CELL_PX = 24          # texture pixels per tag cell (36h11: 6x6 data + 1 black border = 8 cells)
QUIET_CELLS = 2       # white margin around the black square, in cells
NOISE_STD = 2.0       # image noise (grey levels, 8 bit)
BACKGROUND = 110      # grey level of the wall around the white patch


@dataclass(frozen=True)
class Detection:
    """One detected tag: pose in the optical frame and its image corners."""
    p_T_C: np.ndarray      # tag centre in the camera optical frame (m)
    R_C_T: np.ndarray      # tag orientation in the optical frame
    corners: np.ndarray    # (4, 2) image corners: top-left, top-right, bottom-right, bottom-left
    tag_id: int

    @property
    def pixel(self) -> np.ndarray:
        """Image position of the tag centre (intersection of the diagonals)."""
        return self.corners.mean(axis=0)


def tag_frame(position, facing_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(R_IT, P): a vertical tag facing ``facing_yaw``; columns x right, y up, z out."""
    z = np.array([np.cos(facing_yaw), np.sin(facing_yaw), 0.0])
    y = np.array([0.0, 0.0, 1.0])
    return np.column_stack([np.cross(y, z), y, z]), np.asarray(position, float)


class TagCamera:
    """Renders the tag as the vehicle's camera sees it and detects it."""

    def __init__(self, cfg: Config, position, facing_yaw: float, size: float = 1.0,
                 tag_id: int = 0):
        if not (np.isfinite(size) and size > 0):
            raise ValueError(f"size = {size!r}: the tag side must be > 0 m")
        self.camera = Camera.from_config(cfg)
        self.size = float(size)
        self.tag_id = int(tag_id)
        self.R_IT, self.P = tag_frame(position, facing_yaw)
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        if not 0 <= self.tag_id < d.bytesList.shape[0]:
            raise ValueError(f"tag_id = {tag_id!r}: allowed [0, {d.bytesList.shape[0] - 1}]")
        cells = d.markerSize + 2
        marker = cv2.aruco.generateImageMarker(d, self.tag_id, cells * CELL_PX, borderBits=1)
        q = QUIET_CELLS * CELL_PX
        self.texture = cv2.copyMakeBorder(marker, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
        self.metres_per_px = self.size / (cells * CELL_PX)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(d, params)
        h = self.size / 2
        self.object_points = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)

    def _texture_to_tag(self, uv: np.ndarray) -> np.ndarray:
        """Texture pixel-centre coordinates -> points in the tag plane (tag frame, m)."""
        W = self.texture.shape[1]
        half = W * self.metres_per_px / 2
        X = (uv[:, 0] + 0.5) * self.metres_per_px - half
        Y = half - (uv[:, 1] + 0.5) * self.metres_per_px
        return np.column_stack([X, Y, np.zeros(len(uv))])

    def render(self, x, rng: np.random.Generator | None = None) -> np.ndarray | None:
        """The 8-bit grey image from the vehicle in state ``x``; None if the tag patch
        is not entirely in front of the camera."""
        cam = self.camera
        W = self.texture.shape[1]
        tex_corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, W - 0.5],
                                [-0.5, W - 0.5]])
        world = self.P + self._texture_to_tag(tex_corners) @ self.R_IT.T
        pc = np.array([cam.point_in_camera(np.asarray(x, float), p) for p in world])
        if np.any(pc[:, 2] < 0.1):
            return None
        img_corners = np.array([cam.project_camera_point(p) for p in pc])
        H = cv2.getPerspectiveTransform(tex_corners.astype(np.float32),
                                        img_corners.astype(np.float32))
        image = np.full((cam.height, cam.width), BACKGROUND, np.uint8)
        cv2.warpPerspective(self.texture, H, (cam.width, cam.height), dst=image,
                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        if rng is not None:
            noisy = image.astype(float) + rng.normal(0.0, NOISE_STD, image.shape)
            image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return image

    def detect(self, image: np.ndarray | None) -> Detection | None:
        """The tag's pose from an image (None: no tag of this id found)."""
        if image is None:
            return None
        corners, ids, _ = self.detector.detectMarkers(image)
        if ids is None or len(ids) == 0:
            return None
        hits = [i for i, v in enumerate(np.asarray(ids).ravel()) if v == self.tag_id]
        if not hits:
            return None
        c = np.asarray(corners[hits[0]], float).reshape(4, 2)
        ok, rvec, tvec = cv2.solvePnP(self.object_points, c, self.camera.K, np.zeros(5),
                                      flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            return None
        R, _ = cv2.Rodrigues(rvec)
        return Detection(p_T_C=np.asarray(tvec, float).ravel(), R_C_T=R, corners=c,
                         tag_id=self.tag_id)

    def goal(self, x, d_T_C, rng: np.random.Generator | None = None):
        """(x_goal, target_world, detection) from one rendered and detected image, eq. 3;
        None when the tag is not detected."""
        det = self.detect(self.render(x, rng))
        if det is None:
            return None
        P, facing = target_from_detection(self.camera, x, det.p_T_C, det.R_C_T)
        p, yaw = goal_pose(self.camera, P, facing, d_T_C)
        return goal_state(p, yaw), P, det
