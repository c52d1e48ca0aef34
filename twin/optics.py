"""Camera projection of the skin, and :class:`SensorModel` = layout + contact + projection.

Camera frame (mm): X and Y span the image plane, Z along the optical axis towards the skin.
Pixel frame (px): x right, y down, the centre of the top-left pixel at (0, 0); the camera's
X maps to image +x and its Y to image -y, so the skin's +x (rolling direction) appears to
the right and its +y (along the cylinder axis) appears up.

- TacThumb: a webcam in the lid looks straight at the flat pad, ``distance_mm`` away: a
  pinhole, ``u = cx + f X / Z``. Pins pushed in towards the camera by ``dn`` come closer
  (Z smaller), so a press also spreads them outward in the image, as a real one does.
- GR2 TacTip: a fisheye lens in the base, ``camera_depth_mm`` below the dome's rim plane on
  its axis: equidistant fisheye, image radius ``r = f * phi`` (phi = angle of the ray from
  the axis). Pins sit on the spherical cap at the arc-length coordinates of their layout and
  move towards the sphere's centre by ``dn``.

With ``focal_px = 0`` the focal length is chosen so the skin fills the same window a
:class:`inhand.twin.render.RenderParams` with ``window_radius = 0`` draws (the dome's rim on the
window's rim; the pad's pins plus 1.5 pitches within the rectangle), so a renderer and a model
built from the same image size agree without further settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from inhand.twin.contact import ContactParams, ContactState, pin_displacements
from inhand.twin.layouts import Layout, tacthumb_layout, tactip_layout
from inhand.twin.render import AUTO_WINDOW_FILL, RenderParams

__all__ = [
    "FisheyeCamera",
    "PinholeCamera",
    "SensorModel",
    "tacthumb_model",
    "tactip_model",
]


def _centre(width: int, height: int) -> tuple[float, float]:
    return (width - 1) / 2.0, (height - 1) / 2.0


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole projection: (N, 3) camera-frame mm -> (N, 2) px."""

    width: int
    height: int
    focal_px: float
    cx: float
    cy: float

    def project(self, pts: np.ndarray) -> np.ndarray:
        z = pts[:, 2]
        if np.any(z <= 0):
            raise ValueError("a point lies behind the pinhole camera (Z <= 0)")
        return np.stack([self.cx + self.focal_px * pts[:, 0] / z,
                         self.cy - self.focal_px * pts[:, 1] / z], axis=1)


@dataclass(frozen=True)
class FisheyeCamera:
    """Equidistant fisheye: image radius = ``focal_px`` * angle from the axis (rad)."""

    width: int
    height: int
    focal_px: float
    cx: float
    cy: float

    def project(self, pts: np.ndarray) -> np.ndarray:
        rho = np.hypot(pts[:, 0], pts[:, 1])
        phi = np.arctan2(rho, pts[:, 2])
        r = self.focal_px * phi
        safe = np.where(rho > 1e-12, rho, 1.0)
        ux = np.where(rho > 1e-12, pts[:, 0] / safe, 0.0)
        uy = np.where(rho > 1e-12, pts[:, 1] / safe, 0.0)
        return np.stack([self.cx + r * ux, self.cy - r * uy], axis=1)


class SensorModel:
    """One simulated sensor: where its pins appear in its camera's image.

    ``rest_pins_px()`` -> (N, 2) float32 px without contact; ``pins_px(state)`` -> (N, 2)
    float32 px under a :class:`ContactState` (None: at rest), in the layout's pin order.
    ``window``, ``window_center_px``, ``window_radius_px`` describe the sensor's viewing
    window in :class:`inhand.twin.render.RenderParams` terms; :meth:`render_params` fills them in.
    """

    def __init__(
        self,
        name: str,
        layout: Layout,
        contact: ContactParams,
        camera: PinholeCamera | FisheyeCamera,
        window_radius_px: float,
        *,
        distance_mm: float = 0.0,
        axis_x_mm: float = 0.0,
        camera_z_mm: float = 0.0,
    ) -> None:
        self.name = name
        self.layout = layout
        self.contact = contact
        self.camera = camera
        self.width, self.height = camera.width, camera.height
        self.window = "rect" if layout.kind == "tacthumb" else "circle"
        self.window_center_px = (camera.cx, camera.cy)
        self.window_radius_px = float(window_radius_px)
        self._distance = distance_mm
        self._axis_x = axis_x_mm
        self._camera_z = camera_z_mm
        self._rest = self._project(layout.pins_mm, np.zeros(layout.count)).astype(np.float32)
        self._rest.setflags(write=False)

    @property
    def count(self) -> int:
        return self.layout.count

    @property
    def skin_radius_mm(self) -> float:
        """Curvature radius of the skin (mm): the dome's sphere, or inf for the flat pad."""
        return self.layout.cap.sphere_radius_mm if self.layout.cap else math.inf

    def skin_to_camera(self, pins_mm: np.ndarray, dn_mm: np.ndarray) -> np.ndarray:
        """(N, 2) skin mm and (N,) inward displacement mm -> (N, 3) camera-frame mm."""
        if self.layout.cap is None:
            return np.stack([pins_mm[:, 0] - self._axis_x, pins_mm[:, 1],
                             self._distance - dn_mm], axis=1)
        big_r = self.layout.cap.sphere_radius_mm
        rho = np.hypot(pins_mm[:, 0], pins_mm[:, 1])
        alpha = np.arctan2(pins_mm[:, 1], pins_mm[:, 0])
        theta = rho / big_r
        rr = big_r - dn_mm
        return np.stack([rr * np.sin(theta) * np.cos(alpha), rr * np.sin(theta) * np.sin(alpha),
                         rr * np.cos(theta) - self._camera_z], axis=1)

    def _project(self, pins_mm: np.ndarray, dn_mm: np.ndarray) -> np.ndarray:
        return self.camera.project(self.skin_to_camera(pins_mm, dn_mm))

    def rest_pins_px(self) -> np.ndarray:
        """(N, 2) float32 px: the pins with nothing touching the skin."""
        return self._rest.copy()

    def displacements_mm(self, state: ContactState | None) -> np.ndarray:
        """(N, 3) mm on the skin (dx, dy, dn) under ``state``; zeros at rest."""
        if state is None or not state.in_contact:
            return np.zeros((self.count, 3))
        return pin_displacements(self.layout.pins_mm, self.layout.edge_mm, state, self.contact)

    def pins_px(self, state: ContactState | None, offset_mm: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """(N, 2) float32 px of the pins under ``state``; ``offset_mm`` shifts every pin on the
        skin (a slow drift of the skin on its base)."""
        d = self.displacements_mm(state)
        if state is None and offset_mm == (0.0, 0.0):
            return self.rest_pins_px()
        pts = self.layout.pins_mm + d[:, :2] + np.asarray(offset_mm, dtype=np.float64)
        return self._project(pts, d[:, 2]).astype(np.float32)

    def render_params(self, base: RenderParams) -> RenderParams:
        """``base`` with this sensor's image size and window filled in."""
        return base.replace(width=self.width, height=self.height, window=self.window,
                            window_center=self.window_center_px,
                            window_radius=self.window_radius_px)


def tactip_model(
    name: str = "tactip",
    layout: Layout | None = None,
    contact: ContactParams | None = None,
    width: int = 640,
    height: int = 480,
    camera_depth_mm: float = 4.0,
    focal_px: float = 0.0,
) -> SensorModel:
    """A TacTip on a fisheye camera (see the module docstring); 127 pins by default."""
    layout = layout or tactip_layout(127)
    if layout.cap is None:
        raise ValueError("a TacTip model needs a dome layout (tactip_layout)")
    cap = layout.cap
    big_r = cap.sphere_radius_mm
    camera_z = big_r - cap.height_mm - camera_depth_mm  # relative to the sphere's centre
    rim_phi = math.atan2(cap.tip_diameter_mm / 2.0, (big_r - cap.height_mm) - camera_z)
    cx, cy = _centre(width, height)
    window_r = AUTO_WINDOW_FILL * min(width, height) / 2.0
    if focal_px <= 0:
        focal_px = window_r / rim_phi
    else:
        window_r = focal_px * rim_phi
    cam = FisheyeCamera(width, height, focal_px, cx, cy)
    return SensorModel(name, layout, contact or ContactParams(), cam, window_r, camera_z_mm=camera_z)


def tacthumb_model(
    name: str = "thumb",
    layout: Layout | None = None,
    contact: ContactParams | None = None,
    width: int = 640,
    height: int = 480,
    distance_mm: float = 40.0,
    focal_px: float = 0.0,
) -> SensorModel:
    """The TacThumb's pad seen by its pinhole webcam (see the module docstring)."""
    layout = layout or tacthumb_layout()
    if layout.cap is not None:
        raise ValueError("a TacThumb model needs a flat pad layout (tacthumb_layout)")
    xs = layout.pins_mm[:, 0]
    axis_x = float(xs.min() + xs.max()) / 2.0
    half_span = float(xs.max() - xs.min()) / 2.0 + 1.5 * layout.pitch_mm
    cx, cy = _centre(width, height)
    hh = AUTO_WINDOW_FILL * height / 2.0
    hw = hh * width / height
    if focal_px <= 0:
        focal_px = hw * distance_mm / half_span
    cam = PinholeCamera(width, height, focal_px, cx, cy)
    return SensorModel(name, layout, contact or ContactParams(), cam, hh,
                       distance_mm=distance_mm, axis_x_mm=axis_x)
