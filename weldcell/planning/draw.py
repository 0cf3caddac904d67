"""A picture of a plan: obstacles (and their planner inflation), arcs, and each robot's paths."""

from __future__ import annotations

from pathlib import Path

from weldcell.errors import OptionError
from weldcell.planning.plan import Plan, inflated_obstacles
from weldcell.scene import Scene


def draw_plan(plan: Plan, scene: Scene, out: str | Path, dpi: int = 150) -> Path:
    """Write a top-down PNG (or any format matplotlib knows by suffix) of ``plan`` on ``scene``.

    Each robot is drawn in its colour from the scene XML, as in the video and the other plots.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from weldcell.plotting import scene_robot_colours

    out = Path(out)
    colours = [tuple(c[:3]) for c in scene_robot_colours(scene)]
    fig, ax = plt.subplots(figsize=(7.6, 6.4), layout="constrained")
    ws = scene.workspace
    ax.add_patch(Rectangle((ws.x_min, ws.y_min), ws.width_m, ws.height_m, fill=False, lw=2, color="0.3"))
    radius = scene.robots[0].radius_m
    _, inflated = inflated_obstacles(scene, radius, plan.config.margin_m)
    for o, r_in in zip(scene.obstacles, inflated):
        ax.add_patch(Circle(tuple(o.center), r_in, fill=False, ls="--", lw=0.8, color="tab:red", alpha=0.6))
        ax.add_patch(Circle(tuple(o.center), o.radius_m, color="tab:red", alpha=0.35))
        ax.annotate(o.name, tuple(o.center), ha="center", va="center", fontsize=7)
    for a in scene.arcs:
        ax.annotate("", xy=tuple(a.end), xytext=tuple(a.start), arrowprops=dict(arrowstyle="-|>", lw=2.5, color="goldenrod"))
        ax.annotate(f"arc {a.name}", tuple((a.start + a.end) / 2), textcoords="offset points", xytext=(4, 4), fontsize=8)
    for route in plan.routes:
        color = colours[route.robot_index] if route.robot_index < len(colours) else f"C{route.robot_index}"
        ax.plot(*route.start, "o", color=color, ms=7)
        ax.annotate(route.robot, route.start, textcoords="offset points", xytext=(4, -10), fontsize=8, color=color)
        for k, leg in enumerate(route.legs):
            pts = leg.path.sample(0.005)
            ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=1.5, label=route.robot if k == 0 else None)
            arc = scene.arcs[leg.arc_index]
            ax.plot([arc.start[0], arc.end[0]], [arc.start[1], arc.end[1]], "-", color=color, lw=4, alpha=0.5)
    ax.set_xlim(ws.x_min - 0.05, ws.x_max + 0.05)
    ax.set_ylim(ws.y_min - 0.05, ws.y_max + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{plan.config.objective} plan ({plan.method}): path {plan.path_length_m:.2f} m, "
        f"makespan {plan.makespan_s:.1f} s ({plan.makespan_steps} steps)",
        fontsize=9,
    )
    if plan.routes:
        # Outside the cell: inside, it hides whatever sits in that corner.
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=7, frameon=False)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi, bbox_inches="tight")
    except (OSError, ValueError) as exc:
        raise OptionError(f"--out {out}: cannot write the picture ({exc}); pick a writable .png path") from None
    finally:
        plt.close(fig)
    return out
