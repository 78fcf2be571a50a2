"""A small synthetic visuo-tactile dataset where touch really depends on contact.

A two-finger gripper on a 2-D arm reaches an object, squeezes it, lifts it and lets go.
Per episode the object's position, width (where the finger pads meet it) and the grip
force the expert aims for (shown by the object's redness) are random. Touch is zero until
the pads reach the object; after that the normal force is stiffness x (commanded closure -
closure at contact), so it depends on the action; one shear follows the object's slanted
sides (a fraction of the normal force), the other its weight and the lift's acceleration. The
expert is closed-loop on touch: it keeps closing until the measured force reaches its target.

State and action: ``[arm.x, arm.y, hand.left, hand.right]``; touch per finger: normal force
and two shears (N). Two cameras (``top``, ``wrist``), 48 x 64 RGB by default.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STATE_NAMES = ["arm.x", "arm.y", "hand.left", "hand.right"]
TACTILE_NAMES = [
    f"{side}.{axis}" for side in ("left", "right") for axis in ("normal", "shear_x", "shear_y")
]
CAMERAS = ("top", "wrist")
STIFFNESS = 12.0  # N per unit of closure beyond contact
_OPENING = 0.19  # half the finger opening (world units) with the hand open
LIFT_AFTER, LIFT_FRAMES = 12, 10  # frames after reaching; frames of lifting
GAIN = 0.5  # fraction of the remaining distance to its target a joint covers per frame


@dataclass(frozen=True)
class SynthEpisode:
    """One simulated demonstration (frames x values)."""

    state: np.ndarray
    action: np.ndarray
    tactile: np.ndarray
    images: dict[str, np.ndarray]


@dataclass(frozen=True)
class _Scene:
    """The random draw of one episode."""

    object_x: float
    contact: float
    target_force: float
    weight: float
    slope: float
    start_x: float
    t_reach: int
    t_release: int


def _min_jerk(s: float) -> float:
    """Smooth 0 -> 1 profile with zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _draw_scene(rng: np.random.Generator, frames: int) -> _Scene:
    """Random object, force target and phase timing."""
    return _Scene(
        object_x=float(rng.uniform(0.4, 0.85)),
        contact=float(rng.uniform(0.35, 0.6)),
        target_force=float(rng.uniform(2.0, 5.0)),
        weight=float(rng.uniform(0.5, 1.5)),
        slope=float(rng.uniform(-0.4, 0.4)),
        start_x=float(rng.uniform(0.05, 0.2)),
        t_reach=int(rng.integers(12, 17)),
        t_release=frames - int(rng.integers(8, 12)),
    )


def _expert(scene: _Scene, t: int, closure: float, force: float) -> tuple[float, float, float]:
    """Arm x, arm y and finger closure commands at frame t, given the measured grip force.

    Reach the object, close under proportional force control (at most 0.05 per frame)
    toward the target force, lift, then squeeze and relax around the target (as when
    feeling an object), and let go.
    """
    reach = _min_jerk(t / scene.t_reach)
    x = scene.start_x + (scene.object_x - scene.start_x) * reach
    y = 0.7 - 0.5 * reach
    if scene.t_reach <= t < scene.t_release:
        grasp_time = t - scene.t_reach - LIFT_AFTER
        y = 0.2 + 0.5 * _min_jerk(grasp_time / LIFT_FRAMES) if grasp_time > 0 else 0.2
        target = scene.target_force
        if grasp_time > LIFT_FRAMES:
            target *= 1 + 0.3 * np.sin(2 * np.pi * (grasp_time - LIFT_FRAMES) / 10)
        closure += float(np.clip(0.03 * (target - force), -0.05, 0.05))
    elif t >= scene.t_release:
        closure = max(closure - 0.12, 0.0)
        y = 0.7
    return x, y, closure


def simulate_episode(
    rng: np.random.Generator, frames: int = 64, height: int = 48, width: int = 64
) -> SynthEpisode:
    """Run the scripted expert through the toy physics, recording every frame."""
    scene = _draw_scene(rng, frames)
    physics = _Physics(q=np.array([scene.start_x, 0.7, 0.0, 0.0]))
    closure_cmd = 0.0
    states, actions, tactiles, images = [], [], [], {cam: [] for cam in CAMERAS}
    for t in range(frames):
        touch = physics.touch + rng.normal(0.0, 0.01, size=6)
        states.append(physics.q.copy())
        tactiles.append(touch)
        for cam in CAMERAS:
            images[cam].append(_render(cam, physics.q, scene, physics.touch, height, width))
        x, y, closure_cmd = _expert(scene, t, closure_cmd, 0.5 * (touch[0] + touch[3]))
        action = np.array([x, y, closure_cmd, closure_cmd]) + rng.normal(0.0, 0.004, size=4)
        actions.append(action)
        physics.step(action, scene)
    return SynthEpisode(
        state=np.asarray(states, np.float32),
        action=np.asarray(actions, np.float32),
        tactile=np.asarray(tactiles, np.float32),
        images={cam: np.asarray(frames_, np.uint8) for cam, frames_ in images.items()},
    )


@dataclass
class _Physics:
    """Joints that follow their commands, and soft finger pads that press into the object.

    Past the contact closure the pads sink in with a lag; the normal force is
    STIFFNESS x depth, and the depth heads for (commanded closure - contact closure).
    """

    q: np.ndarray
    depth: np.ndarray = field(default_factory=lambda: np.zeros(2))
    velocity_y: float = 0.0
    touch: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def step(self, action: np.ndarray, scene: _Scene) -> None:
        """Advance one frame under ``action``."""
        old = self.q.copy()
        self.q = old + GAIN * (action - old)
        at_object = abs(self.q[0] - scene.object_x) < 0.05 and self.q[1] < 0.75
        reached = at_object & (self.q[2:] >= scene.contact)
        target_depth = np.where(reached, np.maximum(action[2:] - scene.contact, 0.0), 0.0)
        self.depth = self.depth + 0.35 * (target_depth - self.depth)
        if at_object:
            self.q[2:] = np.minimum(self.q[2:], scene.contact + 0.3 * self.depth)
        normal = STIFFNESS * self.depth
        velocity_y = self.q[1] - old[1]
        holding = float(normal.min() > 0.5 and self.q[1] > 0.205)
        self.touch = np.zeros(6)
        self.touch[[0, 3]] = normal
        self.touch[[1, 4]] = scene.slope * normal * np.array([1.0, -1.0])
        self.touch[[2, 5]] = holding * (scene.weight + 20.0 * (velocity_y - self.velocity_y))
        self.velocity_y = velocity_y


def _fill(
    image: np.ndarray,
    rows: tuple[float, float],
    cols: tuple[float, float],
    color: tuple[int, int, int],
) -> None:
    """Paint a clipped rectangle (fractional bounds are rounded)."""
    r0, r1 = (int(round(min(max(v, 0), image.shape[0]))) for v in rows)
    c0, c1 = (int(round(min(max(v, 0), image.shape[1]))) for v in cols)
    image[r0:r1, c0:c1] = color


def _render(
    camera: str, q: np.ndarray, scene: _Scene, touch: np.ndarray, height: int, width: int
) -> np.ndarray:
    """A fixed view of the whole scene (``top``) or a 2x view that follows the gripper (``wrist``).

    World units: the table surface is y = 0; the object is 0.25 tall and as wide as the
    finger opening at contact, so its width tells where the pads will meet it.
    """
    image = np.full((height, width, 3), 40, np.uint8)
    zoom, cx, cy = (1.0, 0.5, 0.42) if camera == "top" else (2.0, q[0], q[1] + 0.05)
    scale = width * zoom

    def rows(y0: float, y1: float) -> tuple[float, float]:
        return height / 2 - (y1 - cy) * scale * 0.7, height / 2 - (y0 - cy) * scale * 0.7

    def cols(x0: float, x1: float) -> tuple[float, float]:
        return width / 2 + (x0 - cx) * scale, width / 2 + (x1 - cx) * scale

    _fill(image, rows(-1.0, 0.0), (0, width), (90, 70, 50))
    lift = max(q[1] - 0.2, 0.0) if touch[[0, 3]].min() > 0.5 else 0.0
    half = _OPENING * (1 - scene.contact)
    redness = int(120 + 135 * (scene.target_force - 2.0) / 3.0)
    _fill(
        image,
        rows(lift, lift + 0.25),
        cols(scene.object_x - half, scene.object_x + half),
        (redness, 60, 40),
    )
    opening = _OPENING * (1 - q[2])
    _fill(
        image,
        rows(q[1] + 0.13, q[1] + 0.19),
        cols(q[0] - opening - 0.03, q[0] + opening + 0.03),
        (60, 90, 220),
    )
    for x in (q[0] - opening, q[0] + opening):
        _fill(image, rows(q[1], q[1] + 0.13), cols(x - 0.02, x + 0.02), (80, 220, 230))
    return image


def synthesize(
    out: str | Path,
    *,
    fmt: str = "lerobot",
    episodes: int = 12,
    seed: int = 0,
    frames: int = 64,
    height: int = 48,
    width: int = 64,
    fps: int = 10,
    cameras: str = "image",
) -> Path:
    """Write a synthetic dataset in LeRobot v3 (``lerobot``) or ACT (``act-hdf5``) layout.

    LeRobot cameras are stored as ``image`` (PNG, lossless) or ``video`` (AV1, lossy).
    """
    rng = np.random.default_rng(seed)
    demos = [simulate_episode(rng, frames, height, width) for _ in range(episodes)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "lerobot":
        from app.offline.lerobot_writer import write_lerobot

        write_lerobot(out, demos, fps=fps, names=_names(), cameras=cameras)
    elif fmt == "act-hdf5":
        _write_act_hdf5(out, demos, fps)
    else:
        raise ValueError(f"unknown format {fmt!r}; choose lerobot or act-hdf5")
    return out


def _names() -> dict[str, list[str]]:
    """Value names per feature (groups are the part before the dot)."""
    return {
        "observation.state": STATE_NAMES,
        "action": STATE_NAMES,
        "observation.tactile": TACTILE_NAMES,
    }


def _write_act_hdf5(out: Path, demos: list[SynthEpisode], fps: int) -> None:
    """One ``episode_N.hdf5`` per demonstration, ACT layout plus ``/observations/tactile``."""
    import h5py

    for index, demo in enumerate(demos):
        with h5py.File(out / f"episode_{index}.hdf5", "w") as handle:
            handle.attrs["sim"] = False
            handle.attrs["fps"] = fps
            handle.attrs["names"] = json.dumps(_names())
            obs = handle.create_group("observations")
            obs.create_dataset("qpos", data=demo.state)
            obs.create_dataset(
                "qvel", data=np.diff(demo.state, axis=0, prepend=demo.state[:1]) * fps
            )
            obs.create_dataset("tactile", data=demo.tactile)
            group = obs.create_group("images")
            for cam, frames_ in demo.images.items():
                group.create_dataset(cam, data=frames_, chunks=(1, *frames_.shape[1:]))
            handle.create_dataset("action", data=demo.action)
