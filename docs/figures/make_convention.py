"""Draw docs/figures/convention.png: the platform frame, a PCW's axis p_i, steering angle phi_i, the
rolling direction e_i and the trailing contact point p_i - b_i e_i (docs/spec.md section 1), the
wrench and twist at the reference point, the joint order. Regenerate: python docs/figures/make_convention.py"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

fig, ax = plt.subplots(figsize=(6, 5.2))
L = 0.5
ax.add_patch(plt.Rectangle((-L / 2, -L / 2), L, L, fill=False, lw=1.5))
ax.annotate("", (0.2, 0), (0, 0), arrowprops=dict(arrowstyle="->", lw=2))
ax.annotate("", (0, 0.2), (0, 0), arrowprops=dict(arrowstyle="->", lw=2))
ax.text(0.21, 0.01, "x (forward)")
ax.text(0.01, 0.21, "y (left)")
ax.plot(0, 0, "ko")
ax.text(-0.11, -0.045, "reference point")
# the wrench and twist act at the reference point; m_z and omega counter-clockwise
arc_m = np.linspace(np.deg2rad(100), np.deg2rad(230), 30)
ax.plot(0.07 * np.cos(arc_m), 0.07 * np.sin(arc_m), "g-", lw=1.2)
ax.annotate("", (0.07 * np.cos(arc_m[-1] + 0.2), 0.07 * np.sin(arc_m[-1] + 0.2)),
            (0.07 * np.cos(arc_m[-1]), 0.07 * np.sin(arc_m[-1])), arrowprops=dict(arrowstyle="->", color="g"))
ax.text(-0.24, -0.2, "F = (f_x, f_y, m_z) [N, N, N m]\ntwist (v_x, v_y, omega) [m/s, m/s, rad/s]\n"
        "at the reference point, platform frame;\nm_z, omega counter-clockwise", color="g", fontsize=8)
p = np.array([0.25, 0.25])
phi = np.deg2rad(35)
b = 0.12  # drawn larger than the real 0.046 m for legibility
e = np.array([np.cos(phi), np.sin(phi)])
c = p - b * e
ax.plot(*p, "bs")
ax.text(p[0] - 0.2, p[1] + 0.04, "steering axis p_i")
ax.plot([p[0], c[0]], [p[1], c[1]], "b-", lw=2)
ax.plot(*c, "ro")
ax.text(c[0] - 0.02, c[1] - 0.05, "wheel centre / contact p_i - b_i e_i (trails)")
w = 0.05
ax.plot([c[0] - w * e[0], c[0] + w * e[0]], [c[1] - w * e[1], c[1] + w * e[1]], "r-", lw=6, alpha=0.5)
ax.annotate("", p + 0.18 * e, p, arrowprops=dict(arrowstyle="->", color="r", lw=1.5))
ax.text(*(p + 0.19 * e), "e_i (rolling +)", color="r")
ax.plot([p[0], p[0] + 0.2], [p[1], p[1]], "k--", lw=0.8)
arc = np.linspace(0, phi, 30)
ax.plot(p[0] + 0.12 * np.cos(arc), p[1] + 0.12 * np.sin(arc), "k-", lw=0.8)
ax.text(p[0] + 0.13, p[1] + 0.02, "phi_i (ccw)")
ax.set_aspect("equal")
ax.set_xlim(-0.35, 0.7)
ax.set_ylim(-0.35, 0.5)
ax.text(-0.34, -0.33, "joints q = [rho_1, phi_1, ..., rho_n, phi_n] (rad); torques in the same order (N m)",
        fontsize=8)
ax.set_title("Platform frame and PCW i (docs/spec.md section 1)")
ax.axis("off")
fig.tight_layout()
fig.savefig(__file__.replace("make_convention.py", "convention.png"), dpi=110)
