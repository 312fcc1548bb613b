"""Draw tendon_geometry.png (the joint geometry used by kinematics.py).

Run: python docs/make_tendon_figure.py [output.png]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Arc, Circle, Polygon  # noqa: E402

from jointvision.tendon.model import TendonGeometry, f_inverse_mm, g_inverse_mm  # noqa: E402

GEOM = TendonGeometry(l1_mm=5.0, l2_mm=7.0, diameter_mm=6.0)
THETA_DEG = 30.0
LINK_MM = 5.0  # drawn length of each link beyond its edge

C_TUBE = "0.35"
C_IN = "tab:red"  # motor 2 tendon: inside of a positive bend
C_OUT = "tab:blue"  # motor 1 tendon: outside of a positive bend
C_DIM = "0.15"


def _rot(theta_rad: float, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return pts @ np.array([[c, s], [-s, c]])


def _link(ax: Axes, x0: float, x1: float, h: float, theta_rad: float = 0.0, ghost: bool = False) -> None:
    pts = _rot(theta_rad, np.array([[x0, -h], [x1, -h], [x1, h], [x0, h]]))
    kw = {"facecolor": "none", "edgecolor": "0.75", "linestyle": "--"} if ghost else {"facecolor": "0.92"}
    ax.add_patch(Polygon(pts, closed=True, lw=1.5, zorder=1, **({"edgecolor": C_TUBE} | kw)))


def _dim(ax: Axes, p0: tuple[float, float], p1: tuple[float, float], text: str, offset: tuple[float, float]) -> None:
    ax.annotate("", xy=p1, xytext=p0, arrowprops={"arrowstyle": "<->", "color": C_DIM, "lw": 1.0})
    mid = ((p0[0] + p1[0]) / 2 + offset[0], (p0[1] + p1[1]) / 2 + offset[1])
    ax.text(*mid, text, ha="center", va="center", fontsize=12, color=C_DIM)


def _angle(ax: Axes, r: float, a0_deg: float, a1_deg: float, text: str, color: str, r_text: float) -> None:
    ax.add_patch(Arc((0, 0), 2 * r, 2 * r, theta1=a0_deg, theta2=a1_deg, color=color, lw=1.5, zorder=4))
    am = math.radians((a0_deg + a1_deg) / 2)
    ax.text(r_text * math.cos(am), r_text * math.sin(am), text, ha="center", va="center", fontsize=13, color=color)


def _pin(ax: Axes) -> None:
    ax.add_patch(Circle((0, 0), 0.28, facecolor="white", edgecolor="k", lw=1.5, zorder=6))
    ax.plot([0], [0], "k.", ms=3, zorder=7)


def _point(ax: Axes, p: np.ndarray, text: str, dx: float, dy: float, color: str = "k") -> None:
    ax.plot(*p, "o", color=color, ms=6, zorder=8)
    ax.text(p[0] + dx, p[1] + dy, text, fontsize=13, ha="center", va="center", color=color, zorder=8)


def draw_rest(ax: Axes, g: TendonGeometry) -> None:
    l1, l2, h = g.l1_mm, g.l2_mm, g.half_diameter_mm
    _link(ax, -l1 - LINK_MM, -l1, h)
    _link(ax, l2, l2 + LINK_MM, h)
    ax.plot([-l1 - LINK_MM - 0.5, l2 + LINK_MM + 0.5], [0, 0], color="0.6", lw=0.8, ls="-.", zorder=0)
    e, dp = np.array([-l1, h]), np.array([l2, h])
    e_b, dp_b = np.array([-l1, -h]), np.array([l2, -h])
    for a, b in ((e, dp), (e_b, dp_b)):
        ax.plot([a[0] - LINK_MM, b[0] + LINK_MM], [a[1], b[1]], color=C_IN if a[1] > 0 else C_OUT, lw=2.5, zorder=3)
    ax.plot([e[0], 0, dp[0]], [e[1], 0, dp[1]], color="k", lw=1.0, ls="--", zorder=2)
    _pin(ax)
    _point(ax, e, "E", -0.1, 0.75)
    _point(ax, dp, r"$D_p$", 0.1, 0.75)
    ax.text(0.0, -0.75, "B", fontsize=13, ha="center", va="center")
    ax.text((e[0] + dp[0]) / 2, h + 0.55, r"$l = l_1 + l_2$", color=C_IN, fontsize=12, ha="center")
    ax.text(-l1 / 2 - 0.5, h / 2 + 0.55, r"$l_{BE}$", fontsize=12, ha="center")
    ax.text(l2 / 2 + 0.3, h / 2 + 0.45, r"$l_{BD}$", fontsize=12, ha="center")
    _dim(ax, (-l1, -h - 1.3), (0, -h - 1.3), r"$l_1$", (0, -0.55))
    _dim(ax, (0, -h - 1.3), (l2, -h - 1.3), r"$l_2$", (0, -0.55))
    ax.plot([-l1, -l1], [-h, -h - 1.6], color=C_DIM, lw=0.6)
    ax.plot([l2, l2], [-h, -h - 1.6], color=C_DIM, lw=0.6)
    ax.plot([0, 0], [-0.3, -h - 1.6], color=C_DIM, lw=0.6)
    _dim(ax, (-l1 - LINK_MM - 0.9, 0), (-l1 - LINK_MM - 0.9, h), r"$D/2$", (-0.9, 0))
    _dim(ax, (l2 + LINK_MM + 0.9, -h), (l2 + LINK_MM + 0.9, h), r"$D$", (0.6, 0))
    a_deg, b_deg = math.degrees(g.alpha_rad), math.degrees(g.beta_rad)
    _angle(ax, 2.2, 180 - a_deg, 180, r"$\alpha$", "tab:green", 2.75)
    _angle(ax, 2.8, 0, b_deg, r"$\beta$", "tab:purple", 3.35)
    _angle(ax, 1.2, b_deg, 180 - a_deg, "", "0.3", 1.0)
    ax.text(0.0, 1.55, r"$\pi-\alpha-\beta$", fontsize=11, ha="center", color="0.3")
    ax.text(-l1 - LINK_MM / 2, 0.45, "proximal link", ha="center", fontsize=10, color="0.3")
    ax.text(l2 + LINK_MM / 2, 0.45, "distal link", ha="center", fontsize=10, color="0.3")
    ax.text(-l1 - LINK_MM, h + 0.4, "tendon 2 (motor 2)", color=C_IN, fontsize=10)
    ax.text(-l1 - LINK_MM, -h - 0.75, "tendon 1 (motor 1)", color=C_OUT, fontsize=10)
    ax.set_title(r"(a) rest, $\theta = 0$: both tendons straight, $|E\,D_p| = l$", fontsize=13)


def draw_bent(ax: Axes, g: TendonGeometry, theta_deg: float) -> None:
    l1, l2, h = g.l1_mm, g.l2_mm, g.half_diameter_mm
    th = math.radians(theta_deg)
    _link(ax, -l1 - LINK_MM, -l1, h)
    _link(ax, l2, l2 + LINK_MM, h, ghost=True)
    _link(ax, l2, l2 + LINK_MM, h, theta_rad=th)
    ax.plot([-l1 - LINK_MM - 0.5, l2 + LINK_MM + 1.6], [0, 0], color="0.6", lw=0.8, ls="-.", zorder=0)
    axis_end = _rot(th, np.array([[l2 + LINK_MM + 1.6, 0.0]]))[0]
    ax.plot([0, axis_end[0]], [0, axis_end[1]], color="0.6", lw=0.8, ls="-.", zorder=0)
    e, e_b = np.array([-l1, h]), np.array([-l1, -h])
    dp, dp_b = _rot(th, np.array([[l2, h], [l2, -h]]))
    dp_far, dp_b_far = _rot(th, np.array([[l2 + LINK_MM, h], [l2 + LINK_MM, -h]]))
    ax.plot([e[0] - LINK_MM, e[0], dp[0], dp_far[0]], [e[1], e[1], dp[1], dp_far[1]], color=C_IN, lw=2.5, zorder=3)
    ax.plot(
        [e_b[0] - LINK_MM, e_b[0], dp_b[0], dp_b_far[0]],
        [e_b[1], e_b[1], dp_b[1], dp_b_far[1]],
        color=C_OUT,
        lw=2.5,
        zorder=3,
    )
    ax.plot([e[0], 0, dp[0]], [e[1], 0, dp[1]], color=C_IN, lw=1.0, ls="--", zorder=2)
    ax.plot([e_b[0], 0, dp_b[0]], [e_b[1], 0, dp_b[1]], color=C_OUT, lw=1.0, ls="--", zorder=2)
    _pin(ax)
    _point(ax, e, "E", -0.1, 0.75)
    _point(ax, dp, r"$D_p'$", -0.5, 0.6)
    _point(ax, e_b, "E", -0.1, -0.75)
    _point(ax, dp_b, r"$D_p'$", 0.7, -0.4)
    ax.text(0.45, -0.55, "B", fontsize=13, ha="center", va="center")
    # angles at B
    ang = lambda p: math.degrees(math.atan2(p[1], p[0]))  # noqa: E731
    _angle(ax, 1.6, ang(dp), ang(e), r"$\gamma$", C_IN, 2.05)
    _angle(ax, 1.3, ang(e_b), ang(dp_b) + 360, "", C_OUT, 1.0)
    ax.text(-1.75, -1.35, r"$\gamma_{out}$", fontsize=12, color=C_OUT, ha="center")
    _angle(ax, l2 + LINK_MM + 1.4, 0, theta_deg, r"$\theta$", "k", l2 + LINK_MM + 2.1)
    dl_in, dl_out = float(f_inverse_mm(g, theta_deg)), float(g_inverse_mm(g, theta_deg))
    mid_in, mid_out = (e + dp) / 2, (e_b + dp_b) / 2
    ax.text(mid_in[0] - 1.6, mid_in[1] + 1.3, rf"$l-\Delta L$ = {g.l - dl_in:.2f} mm", color=C_IN, fontsize=11)
    ax.text(mid_out[0] + 0.6, mid_out[1] - 1.2, rf"$l+\Delta L$ = {g.l + dl_out:.2f} mm", color=C_OUT, fontsize=11)
    ax.text(
        -l1 - LINK_MM,
        -h - 2.6,
        r"inside tendon (pulled, $f$):  $\theta = \pi - (\alpha+\beta+\gamma)$,  "
        r"$\gamma = \angle E B D_p'$,  $|E D_p'| = l - \Delta L$" + "\n"
        r"outside tendon (paid out, $g$):  $\theta = \beta - \psi$,  $\psi = \pi - (\alpha + \gamma_{out})$,  "
        r"$|E D_p'| = l + \Delta L$",
        fontsize=11,
        va="top",
    )
    ax.set_title(
        rf"(b) bent, $\theta = +{theta_deg:g}^\circ$ (motor 2 pulls tendon 2, motor 1 pays out tendon 1)",
        fontsize=13,
    )


def main(out: str | Path = "tendon_geometry.png") -> None:
    """Render both panels to ``out``."""
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(11, 12.5))
    draw_rest(ax0, GEOM)
    draw_bent(ax1, GEOM, THETA_DEG)
    for ax in (ax0, ax1):
        ax.set_aspect("equal")
        ax.axis("off")
    ax0.set_xlim(-12.5, 14.5)
    ax0.set_ylim(-6.5, 5.0)
    ax1.set_xlim(-12.5, 15.5)
    ax1.set_ylim(-9.5, 11.0)
    fig.text(
        0.5,
        0.01,
        f"example: l1 = {GEOM.l1_mm:g} mm, l2 = {GEOM.l2_mm:g} mm, D = {GEOM.diameter_mm:g} mm "
        f"(alpha = {math.degrees(GEOM.alpha_rad):.1f} deg, beta = {math.degrees(GEOM.beta_rad):.1f} deg)",
        ha="center",
        fontsize=10,
        color="0.3",
    )
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).with_name("tendon_geometry.png"))
