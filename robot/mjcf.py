"""MJCF generation: the TDCR as a chain of rigid links with elastic joints and spatial tendons.

MuJoCo 4 has no cable plugin and no ``<composite>``, and ``flexcomp`` bodies only slide, so the
backbone is a rigid-link chain (as in ContinuumRoboticsLab's opencr-mujoco): bending stiffness of a
joint is E·I / (length of rod it stands for), torsion G·J / (that length).

Layout (n = backbone.discs, l = disc spacing, disc k at arc length s_k = k·l, disc 0 = base plate):

* a joint sits at every disc, k = 0..n: two bending hinges (about the local x and y axes, the
  order alternating, see :func:`joint_axes`) and, with ``torsion``, a hinge about the local z axis;
* joints 0 and n stand for half an interval each, so they get twice the stiffness (trapezoidal rule);
  under a pure moment the disc centres then lie exactly on the circular arc and the tip frame has
  exactly the arc's tangent;
* body ``link{k}`` (k = 1..n) is the rod from disc k-1 to disc k; disc k-1's routing holes (sites)
  sit at its base, just distal of joint k-1, so the tendon's lever arm about each joint is
  r·cos θ (error second order in the joint angle θ), not r + l·θ/4 as with mid-interval joints;
* body ``tip`` (distal of joint n) carries the last disc, the tendon ends and the ``tip`` site;
* where a segment ends before the tip, the internal moment jumps (its tendons end there), so the
  joint at that disc is split into two halves of twice the stiffness, ``j{k}`` before and
  ``j{k}b`` after a zero-length body ``disc{k}`` that carries the disc and the tendon ends; joint
  ``j{k}`` then sees the ending tendons' pull over its half interval only;
* each tendon is a spatial tendon through its hole in every disc from the base plate (fixed to the
  world) to the last disc of the segment it ends in.

A tendon motor per actuator (``gear=-1``, so ``ctrl`` is the tension in N) is included for users who
step the dynamics (the sim package); the statics solver ignores it and applies tensions directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco

from robot.description import RobotDescription

__all__ = ["build_mjcf", "build_model", "joint_axes", "ModelLayout", "JOINT_AXES"]

JOINT_AXES = ("x", "y", "z")
_MIN_MASS_KG = 1e-6  # MuJoCo needs a positive mass on every moving body


@dataclass(frozen=True)
class ModelLayout:
    """Names inside the generated model, so that callers need not parse strings."""

    joint_names: tuple[str, ...]  # in qpos / dof order
    point_bodies: tuple[str, ...]  # bodies whose origins are the disc centres, base to tip
    tendon_names: tuple[str, ...]
    tip_site: str = "tip"
    dofs_per_joint: int = 3


def joint_axes(k: int, torsion: bool) -> tuple[str, ...]:
    """Hinge axes of the joint at disc k, in order.

    Two hinges in a row, R_x(a)·R_y(b), carry a spurious twist of a·b/2 that the elastic energy does
    not see; over many links it turns the bending plane (2.6 mrad at 4.6 N on the demo robot).  The
    order alternates from disc to disc so that these second-order twists cancel pairwise.
    """
    bend = ("x", "y") if k % 2 == 0 else ("y", "x")
    return bend + (("z",) if torsion else ())


def _layout(desc: RobotDescription) -> ModelLayout:
    n = desc.backbone.discs
    boundaries = {seg.end_disc for seg in desc.segments[:-1]}
    joints = tuple(f"j{k}{suffix}_{a}" for k in range(n + 1)
                   for suffix in (("", "b") if k in boundaries else ("",))
                   for a in joint_axes(k, desc.torsion))
    bodies = tuple(f"link{k}" for k in range(1, n + 1)) + ("tip",)
    return ModelLayout(joints, bodies, tuple(t.name for t in desc.tendons),
                       dofs_per_joint=3 if desc.torsion else 2)


def _f(x: float) -> str:
    return f"{x:.10g}"


def build_mjcf(desc: RobotDescription, *, damping_s: float = 0.01) -> str:
    """The MJCF text of ``desc``.  ``damping_s``: joint damping as a multiple of stiffness (s)."""
    bb = desc.backbone
    n = bb.discs
    l = bb.disc_spacing_m
    k_bend = bb.bending_stiffness_nm2 / l
    k_twist = bb.torsional_stiffness_nm2 / l
    rod_r = bb.outer_diameter_m / 2
    r_max = max(t.routing_radius_m for t in desc.tendons)
    disc_r = bb.disc_diameter_m / 2 if bb.disc_diameter_m else r_max + 0.0015
    rod_mass = max(bb.density_kg_m3 * bb.area_m2 * l, _MIN_MASS_KG)
    disc_mass = max(bb.disc_mass_kg, _MIN_MASS_KG)
    axes = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}
    # The last disc of every tendon, for routing.
    end_disc = [desc.segments[t.segment].end_disc for t in desc.tendons]

    # Discs where some tendons end before the tip: the moment jumps there.
    boundaries = {seg.end_disc for seg in desc.segments[:-1]}

    def joints(k: int, indent: str, suffix: str = "") -> list[str]:
        # End joints, and the two halves of a split joint, stand for half an interval each.
        scale = 2.0 if k in (0, n) or k in boundaries else 1.0
        out = []
        for a in joint_axes(k, desc.torsion):
            stiff = scale * (k_twist if a == "z" else k_bend)
            out.append(f'{indent}<joint name="j{k}{suffix}_{a}" type="hinge" axis="{axes[a]}" '
                       f'stiffness="{_f(stiff)}" damping="{_f(stiff * damping_s)}"/>')
        return out

    def disc(k: int, indent: str) -> list[str]:
        """Disc k's plate and routing holes, at the origin of the current body."""
        out = [f'{indent}<geom name="disc{k}" type="cylinder" size="{_f(disc_r)} 0.0005" '
               f'mass="{_f(disc_mass)}" rgba="0.8 0.8 0.85 1"/>']
        for i, t in enumerate(desc.tendons):
            if k <= end_disc[i]:
                x = t.routing_radius_m * math.cos(t.angle_rad)
                y = t.routing_radius_m * math.sin(t.angle_rad)
                out.append(f'{indent}<site name="d{k}_{t.name}" pos="{_f(x)} {_f(y)} 0" size="0.0004"/>')
        return out

    lines = [
        f'<mujoco model="{desc.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option gravity="{} {} {}" integrator="implicitfast"/>'.format(*map(_f, desc.gravity_m_s2)),
        '  <default><geom contype="0" conaffinity="0"/></default>',
        "  <worldbody>",
    ]
    # Disc 0 is the base plate, fixed to the world: tendons pass through it to the actuators.
    lines += disc(0, "    ")
    indent = "    "
    depth = 0
    for k in range(1, n + 1):
        pos = _f(0.0 if k == 1 else l)
        if k - 1 in boundaries:
            # Split joint: half before the disc (it sees the ending tendons), half after.
            lines.append(f'{indent}<body name="disc{k - 1}" pos="0 0 {pos}">')
            lines += joints(k - 1, indent + "  ")
            lines += disc(k - 1, indent + "  ")
            indent += "  "
            depth += 1
            lines.append(f'{indent}<body name="link{k}">')
            lines += joints(k - 1, indent + "  ", "b")
        else:
            lines.append(f'{indent}<body name="link{k}" pos="0 0 {pos}">')
            lines += joints(k - 1, indent + "  ")
            if k >= 2:
                lines += disc(k - 1, indent + "  ")
        indent += "  "
        depth += 1
        lines.append(f'{indent}<geom name="rod{k}" type="capsule" fromto="0 0 0 0 0 {_f(l)}" '
                     f'size="{_f(rod_r)}" mass="{_f(rod_mass)}" rgba="0.3 0.3 0.35 1"/>')
    lines.append(f'{indent}<body name="tip" pos="0 0 {_f(l)}">')
    lines += joints(n, indent + "  ")
    lines += disc(n, indent + "  ")
    lines.append(f'{indent}  <site name="tip" size="0.001"/>')
    lines.append(f"{indent}</body>")
    for _ in range(depth):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines.append("  </worldbody>")
    lines.append("  <tendon>")
    for i, t in enumerate(desc.tendons):
        lines.append(f'    <spatial name="{t.name}" width="0.0002" rgba="0.9 0.3 0.2 1">')
        lines += [f'      <site site="d{k}_{t.name}"/>' for k in range(end_disc[i] + 1)]
        lines.append("    </spatial>")
    lines.append("  </tendon>")
    lines.append("  <actuator>")
    for t, a in zip(desc.tendons, desc.actuators, strict=True):
        lines.append(f'    <motor name="{a.id}" tendon="{t.name}" gear="-1" '
                     f'ctrlrange="0 {_f(a.force_max_n)}"/>')
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def build_model(desc: RobotDescription) -> tuple[mujoco.MjModel, ModelLayout]:
    """Compile ``desc`` into a MuJoCo model; returns it with the names of its parts."""
    return mujoco.MjModel.from_xml_string(build_mjcf(desc)), _layout(desc)
