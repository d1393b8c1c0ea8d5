"""The scripted demonstrator: stands in for kinesthetic teaching in the simulator.

Like the human demonstrators of the paper it works in rings around the clay:

1. an *opening* ring: pinches near the cylinder's edge whose inner finger digs into the solid
   cylinder and pushes the clay outwards into a wall (this opens the bowl);
2. one or two *shaping* rings that push the wall out towards the requested diameter, squeezing it
   thinner, tilted outwards (Rx) more for larger diameters (flared walls), near-vertical for small
   ones;

and it looks at the clay before every pinch (closed loop): the local rim radius and height in
the cloud decide where the fingers go so that the outer wall lands on the ring's target radius.
The variety of a human comes from the seed: start angle, direction around the wall, which ring
goes which way, the number of pinches per ring, and a few mm / degrees of noise on every action.
With the convex finger always inside the bowl (Rz = angle + 90 deg), the pinches of a ring span
the full 360 deg of Rz, wrapped into the robot's window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinchbot.config import check
from pinchbot.data.episode import Episode
from pinchbot.frames import N_POINTS, STAGE_CENTER_XY_M, STAGE_TOP_Z_M, wrap_rz_deg
from pinchbot.metrics import bowl_axis_xy, bowl_radius
from pinchbot.sim.world import ClayWorld, SimConfig, cylinder_radius_m

DIAMETER_RANGE_M = (0.07, 0.12)
# With ``extrapolate=True`` the ring plan is extended linearly past the demonstrations' range, for
# goals outside it (steering experiments). Measured from 5.5-7.5 cm cylinders: "13 cm" gives
# 123-126 mm bowls, "6 cm" 63-70 mm ones.
EXTRAPOLATED_RANGE_M = (0.06, 0.13)


@dataclass
class DemonstratorConfig:
    """How the demonstrator pinches. Lengths in m, angles in deg.

    base_m: clay left under the fingertips (the bowl's floor).
    rx_small_deg / rx_large_deg: wall tilt of the last ring for a 7 cm / 12 cm bowl.
    d_open_m / d_final_m: fingertip distance of the opening / last ring (rings in between interpolate).
    d_small_extra_m: added to d_final_m for a 7 cm bowl (tapering to 0 at 12 cm).
    spacing: pinch spacing along the ring as a fraction of the finger width (< 1 overlaps).
    pos_noise_m / angle_noise_deg / d_noise_m: the demonstrator's hand noise (std).
    tilt_gain: how much of the tilted wall's outward lean above the TCP the aim allows for.
    tilt_reach_m: the height of wall the shaping fingers take in (taller walls are pinched higher up).
    min_pinches / max_pinches: episode length bounds; finishing pinches fill up to the target.
    finish_gain: a finishing pinch that widens the bowl aims this many times the radius error past the target.
    wide_push_m / flare_push_m: how far past the target the last ring aims for the widest expansions /
        for a 12 cm bowl (tapering to 0 at 10 cm).
    bias_gain: how much of a ring's miss the next ring corrects for.
    upright_pull_m: how far inside the target the last ring aims for bowls below 10.5 cm.
    open_reach_m: how much further out the opening ring pushes for a 12 cm bowl (0 at 7 cm).
    tolerance_m: finishing pinches stop once the bowl radius is within this of the target.
    """

    base_m: float = 0.008
    rx_small_deg: float = 2.0
    rx_large_deg: float = 38.0
    d_open_m: float = 0.014
    d_final_m: float = 0.009
    d_small_extra_m: float = 0.002
    spacing: float = 0.9
    pos_noise_m: float = 0.0012
    angle_noise_deg: float = 2.0
    d_noise_m: float = 0.0004
    tilt_gain: float = 0.6
    tilt_reach_m: float = 0.09
    finish_gain: float = 1.0
    wide_push_m: float = 0.0035
    open_reach_m: float = 0.012
    flare_push_m: float = 0.002
    bias_gain: float = 1.0
    upright_pull_m: float = 0.0006
    min_pinches: int = 21
    max_pinches: int = 31
    tolerance_m: float = 0.0009

    def __post_init__(self):
        check(self.base_m >= 0, "demonstrator.base_m must be >= 0")
        check(0 < self.d_final_m <= self.d_open_m, "demonstrator needs 0 < d_final_m <= d_open_m")
        check(0.3 <= self.spacing <= 2.0, "demonstrator.spacing must be in [0.3, 2]")
        check(1 <= self.min_pinches <= self.max_pinches, "demonstrator needs 1 <= min_pinches <= max_pinches")


def _local_rim(cloud: np.ndarray, axis_xy: np.ndarray, phi: float, half_width_rad: float = 0.35):
    """(outer radius, rim height above the stage) of the wall near angle ``phi`` [rad]."""
    rel = cloud[:, :2] - axis_xy
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    near = np.abs(np.angle(np.exp(1j * (ang - phi)))) < half_width_rad
    pts = cloud[near] if near.sum() > 20 else cloud
    r = np.linalg.norm(pts[:, :2] - axis_xy, axis=1)
    return float(np.quantile(r, 0.95)), float(np.quantile(pts[:, 2], 0.97) - STAGE_TOP_Z_M)


class Demonstrator:
    """Makes a bowl of a requested outer diameter from a cylinder, seeded."""

    def __init__(self, config: DemonstratorConfig | None = None, sim_config: SimConfig | None = None):
        self.config = config or DemonstratorConfig()
        self.sim_config = sim_config or SimConfig()

    def plan_rings(self, rng: np.random.Generator, height_m: float, diameter_m: float) -> list[dict]:
        """Ring targets: radius [m] of the outer wall, tilt, d, and the number of pinches."""
        c = self.config
        s = (diameter_m - DIAMETER_RANGE_M[0]) / (DIAMETER_RANGE_M[1] - DIAMETER_RANGE_M[0])
        r0 = cylinder_radius_m(height_m, self.sim_config.volume_m3)
        width = self.sim_config.gripper.width_m
        radius = diameter_m / 2
        rx_final = c.rx_small_deg + s * (c.rx_large_deg - c.rx_small_deg)
        # Tall, near-vertical walls of small bowls hold more clay per cm: squeeze them less.
        d_final = c.d_final_m + (1.0 - s) * c.d_small_extra_m
        n_shaping = 1 if radius - r0 < 0.022 else 2 if radius - r0 < 0.034 else 3
        # The opening ring's outer finger closes just outside the cylinder (further in for small bowls).
        rings = [
            dict(
                kind="open", radius=min(r0 + 0.003 + s * c.open_reach_m, radius - 0.006), rx=0.0, d=c.d_open_m
            )
        ]
        for k in range(1, n_shaping + 1):
            f = k / n_shaping
            rings.append(
                dict(
                    kind="shape",
                    radius=r0 + f * (radius - r0),
                    rx=f * rx_final,
                    d=c.d_open_m + f * (d_final - c.d_open_m),
                )
            )
        # Flared walls spring back inwards a little, and the widest expansions (tall cylinders to wide
        # bowls) fall short: aim the last ring past the target.
        push = max(s - 0.6, 0.0) / 0.4 * c.flare_push_m + (c.wide_push_m if n_shaping == 3 else 0.0)
        # Near-vertical walls bulge out a little where the pinches squeeze clay sideways: aim inside.
        rings[-1]["radius"] += push - (c.upright_pull_m if s < 0.7 else 0.0)
        if n_shaping == 1:
            # Small bowls: a last ring to even the wall at the final radius.
            rings.append(dict(kind="shape", radius=radius, rx=rx_final, d=d_final))
        for k, ring in enumerate(rings):
            mid = max(ring["radius"] - ring["d"] / 2, 0.012)
            # The last ring covers the whole wall; rings on the way may leave gaps the next one closes.
            spacing = c.spacing * (1.0 if k == len(rings) - 1 else 1.4)
            n = int(np.ceil(2 * np.pi * mid / (spacing * width)))
            ring["n"] = int(np.clip(n + rng.integers(-1, 2), 4, 16))
        # Leave a few pinches of the budget for the finishing touches; thin out the rings on the way first.
        while sum(r["n"] for r in rings) > c.max_pinches - 4:
            on_the_way = [r for r in rings[:-1] if r["n"] > 4]
            max(on_the_way or rings, key=lambda r: r["n"])["n"] -= 1
        return rings

    def demonstrate(
        self,
        height_m: float,
        diameter_m: float,
        seed: int,
        n_points: int = N_POINTS,
        world: ClayWorld | None = None,
        extrapolate: bool = False,
    ) -> Episode:
        """Run the demonstrator from a fresh cylinder -> Episode with T+1 clouds and T actions.

        ``extrapolate``: accept diameters in ``EXTRAPOLATED_RANGE_M`` (the plan extended linearly)."""
        lo, hi = EXTRAPOLATED_RANGE_M if extrapolate else DIAMETER_RANGE_M
        if not lo - 1e-9 <= diameter_m <= hi + 1e-9:
            raise ValueError(f"bowl diameter must be in [{lo:g}, {hi:g}] m, got {diameter_m}")
        c = self.config
        rng = np.random.default_rng(seed)
        world = world or ClayWorld(self.sim_config, seed=seed)
        world.reset(height_m, seed=seed)
        rings = self.plan_rings(rng, height_m, diameter_m)
        start = rng.uniform(0, 2 * np.pi)
        clouds = [world.sample_surface(n_points)]
        actions = []

        def pinch(ring, phi):
            a = self._pinch_action(rng, clouds[-1], ring, phi)
            world.pinch(a)
            actions.append(a)
            clouds.append(world.sample_surface(n_points))

        bias = 0.0
        for k, ring in enumerate(rings):
            direction = rng.choice([-1.0, 1.0])
            offset = start + (0.5 * k + rng.uniform(-0.2, 0.2)) * 2 * np.pi / ring["n"]
            target = dict(ring, radius=ring["radius"] - bias) if ring["kind"] == "shape" else ring
            for i in range(ring["n"]):
                pinch(target, offset + direction * i * 2 * np.pi / ring["n"])
            if ring["kind"] == "shape":
                # Look at the result: what the ring missed by is corrected in the next one.
                bias += c.bias_gain * (bowl_radius(clouds[-1]) - ring["radius"])
        # Finishing touches: pinch the sector that is furthest off until the bowl is on target.
        final = dict(rings[-1])
        radius = diameter_m / 2
        while len(actions) < c.max_pinches and (
            len(actions) < c.min_pinches or abs(bowl_radius(clouds[-1]) - radius) > c.tolerance_m
        ):
            cloud = clouds[-1]
            axis = bowl_axis_xy(cloud)
            angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            local = np.array([_local_rim(cloud, axis, phi)[0] for phi in angles])
            too_big = bowl_radius(cloud) > radius
            worst = int(np.argmax(local) if too_big else np.argmin(local))
            phi = angles[worst]
            # Aim a little past the target, as a person would when correcting; a sector that lags
            # far behind is pushed further.
            nudge = (
                -c.tolerance_m if too_big else c.tolerance_m + c.finish_gain * max(radius - local[worst], 0.0)
            )
            # Pushing a bulge in, squeeze less (larger d) so less clay escapes sideways.
            d = final["d"] + (0.002 if too_big else 0.0)
            pinch(dict(final, radius=radius + nudge - 0.5 * bias, d=d), phi + rng.normal(0, 0.05))
        return Episode(
            clouds=np.stack(clouds),
            actions=np.stack(actions),
            initial_height_m=height_m,
            goal_diameter_m=diameter_m,
            seed=seed,
            source="sim",
            info={"rings": [dict(r) for r in rings], "torn": world.torn},
        )

    def _pinch_action(self, rng, cloud, ring, phi) -> np.ndarray:
        c = self.config
        g = self.sim_config.gripper
        axis = bowl_axis_xy(cloud)
        rx = ring["rx"] + rng.normal(0, c.angle_noise_deg)
        d = ring["d"] + rng.normal(0, c.d_noise_m)
        t = np.deg2rad(rx)
        # Fingertips at the floor height; the pad centre (TCP) sits tip_m back along the tilted tool.
        _, rim_h = _local_rim(cloud, axis, phi)
        # Fingertips at the floor, or high enough that the wall above them fits between the tilted
        # fingers (a tall wall is flared from its upper part, as a potter would); the pad centre
        # (TCP) sits tip_m back along the tilted tool.
        tip_rel = c.base_m if ring["kind"] == "open" else max(c.base_m, rim_h - c.tilt_reach_m)
        z_rel = tip_rel + g.tip_m * np.cos(t) + 0.01 * np.sin(t)
        if ring["kind"] == "open":
            r_tcp = ring["radius"] - d / 2
        else:
            # The outer finger's inner face at the rim should land on the ring radius.
            r_tcp = (
                ring["radius"]
                - (d / 2) / np.cos(t)
                - c.tilt_gain * np.clip(rim_h - z_rel, 0.0, c.tilt_reach_m) * np.tan(t)
            )
        r_tcp += rng.normal(0, c.pos_noise_m)
        centre = np.asarray(STAGE_CENTER_XY_M)
        x, y = centre + r_tcp * np.array([np.cos(phi), np.sin(phi)])
        z = STAGE_TOP_Z_M + z_rel + rng.normal(0, c.pos_noise_m)
        rz = float(wrap_rz_deg(np.rad2deg(phi) + 90.0 + rng.normal(0, c.angle_noise_deg)))
        ry = rng.normal(0, c.angle_noise_deg)
        # Executed exactly as stored (float32), so replaying an Episode reproduces it bit for bit.
        return np.array([x, y, z, rx, ry, rz, d], dtype=np.float32).astype(np.float64)


def demonstrate(
    height_m: float,
    diameter_m: float,
    seed: int,
    n_points: int = N_POINTS,
    config: DemonstratorConfig | None = None,
    sim_config: SimConfig | None = None,
    extrapolate: bool = False,
) -> Episode:
    """One demonstration: a bowl of ``diameter_m`` from a cylinder of ``height_m`` (seeded);
    ``extrapolate``: also 6-7 and 12-13 cm (see ``EXTRAPOLATED_RANGE_M``)."""
    return Demonstrator(config, sim_config).demonstrate(
        height_m, diameter_m, seed, n_points, extrapolate=extrapolate
    )
