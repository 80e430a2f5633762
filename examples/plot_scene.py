"""Draw the simulated spindle scene and the true paths (docs/figures/scene.png).

Run: .venv/bin/python examples/plot_scene.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cspace_bayes.simulate import SPINDLE_SCENE, simulate_spindle

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "scene.png"


def world(q, points):
    y, z, theta, _ = q
    r = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return (r @ np.asarray(points).T).T + np.array([y, z])


def main():
    sim = simulate_spindle(seed=0)
    scene = SPINDLE_SCENE
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1.6, 1]})
    # Environment edges as segments around the region where they are used.
    spans = {
        "10": (-0.14, 0.08),
        "8": (0.19, 0.30),
        "3": (0.42, 0.75),
        "13": (0.48, 0.56),
        "14": (0.26, 0.30),
        "16": (0.50, 0.62),
        "15": (0.21, 0.25),
    }
    for name, (lo, hi) in spans.items():
        b, e, f = scene.edges[name]
        t = np.linspace(lo, hi, 2)
        if abs(f) > abs(e):  # mostly horizontal: parametrise by y
            pts = np.column_stack([t, (b - e * t) / f])
        else:
            pts = np.column_stack([(b - f * t) / e, t])
        ax.plot(pts[:, 0], pts[:, 1], color="0.3", lw=2.5)
        mid = pts.mean(axis=0)
        ax.annotate(name, mid, xytext=(4, 4), textcoords="offset points", color="0.2")
        ax.arrow(*mid, 0.015 * e, 0.015 * f, head_width=0.004, color="tab:green")
    for name in ("5", "1"):
        ax.plot(*scene.vertices[name], "s", color="0.2")
        ax.annotate(name, scene.vertices[name], xytext=(4, -12), textcoords="offset points")
    # The spindle in its assembled pose (state 1), body and head.
    df = sim.demonstrations
    q = sim.true_q[np.flatnonzero(df.state.to_numpy() == "1")[0]]
    body = world(q, [(0, -0.011), (0.5, -0.011), (0.5, 0.011), (0, 0.011), (0, -0.011)])
    head = world(
        q,
        [
            (0.5 - q[3], -0.011),
            (0.586 - q[3], -0.011),
            (0.586 - q[3], 0.011),
            (0.5 - q[3], 0.011),
            (0.5 - q[3], -0.011),
        ],
    )
    ax.fill(body[:, 0], body[:, 1], color="tab:blue", alpha=0.35, label="body (state 1)")
    ax.fill(head[:, 0], head[:, 1], color="tab:orange", alpha=0.6, label="head")
    for name, xy in [("b", (0, -0.011)), ("j", (0.44, -0.011)), ("h", (0.5, -0.011))]:
        p = world(q, [xy])[0]
        ax.plot(*p, "o", color="tab:blue")
        ax.annotate(name, p, xytext=(-3, -13), textcoords="offset points", color="tab:blue")
    for name, xy in [("c", (0.586 - q[3], 0.011)), ("d", (0.586 - q[3], -0.011))]:
        p = world(q, [xy])[0]
        ax.plot(*p, "o", color="tab:orange")
        ax.annotate(name, p, xytext=(4, 2), textcoords="offset points", color="tab:orange")
    ax.set_aspect("equal")
    ax.set_xlabel("y (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("Scene: environment edges (outward normals in green), spindle at state 1")
    ax.legend(loc="upper left")
    # The true paths in (y, theta), coloured by demonstration.
    for demo, rows in df.groupby("demo"):
        qq = sim.true_q[rows.index]
        ax2.plot(qq[:, 0], np.degrees(qq[:, 2]), lw=1, label=demo)
    ax2.set_xlabel("y (m)")
    ax2.set_ylabel("θ (deg)")
    ax2.set_title("True paths of the six demonstrations")
    ax2.legend(ncol=3, fontsize=8)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
