"""The paper's figures (section IV) from a study's exported runs, plus a time-space diagram.

Every function reads run directories (``DIR/runs/<participant>-<condition>``) and the
study's ``metrics.csv`` table and writes one figure as PNG (and PDF on request,
:func:`hsc_cosim.analysis.style.save_figure`), in one style: condition colours as in every other
figure, units on the axes, n per group, the silent failure marked, collisions marked,
censored values (a jam still alive at the window's end) drawn as censored.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from hsc_cosim.analysis.parallel import forked_map
from hsc_cosim.analysis.stats import kaplan_meier
from hsc_cosim.analysis.style import (
    COLLISION_STYLE,
    CONDITION_COLOURS,
    FAILURE_STYLE,
    OKABE_ITO,
    PEDAL_COLOURS,
    pdf_copies,
    pdf_wanted,
    save_figure,
)

from hsc_cosim.metrics.registry import RING, of_kind
from hsc_cosim.scenario.conditions import FAILURE_CONDITIONS, PAPER_CONDITIONS
from hsc_cosim.storage.atomic import read_json
from hsc_cosim.storage.rundir import NotKeptError, read_table

BOXES = tuple((m.key, m.heading) for m in of_kind(RING) if m.figure == "boxplots")
"""The metrics of the box plots (key, axis label): the registry's."""
CLOSE_GAP_M = 3.0  # a gap this small before the failure is flagged in gap_after_failure


def _run(study: Path, ok: pd.DataFrame, participant: int, condition: str) -> Path:
    """The run directory of ``participant`` in ``condition`` (its first, in a grid)."""
    rows = ok.loc[(ok["participant"] == participant) & (ok["condition"] == condition), "session"]
    return study / "runs" / (rows.iloc[0] if len(rows) else f"{participant:02d}-{condition}")


def representative(metrics: pd.DataFrame) -> int:
    """The participant whose manual platoon speed std is the median one."""
    man = metrics[(metrics["condition"] == "manual") & metrics["platoon_speed_std_mps"].notna()]
    if man.empty:
        return int(metrics["participant"].min())
    order = man.sort_values("platoon_speed_std_mps")
    return int(order["participant"].iloc[(len(order) - 1) // 2])


def _conditions(ok: pd.DataFrame, participant: int) -> list[str]:
    """The conditions of ``participant`` among the verified sessions ``ok``."""
    done = set(ok.loc[ok["participant"] == participant, "condition"])
    return [c for c in PAPER_CONDITIONS if c in done]


def _failure_s(ok: pd.DataFrame, condition: str) -> float | None:
    fail = pd.to_numeric(
        ok.loc[ok["condition"] == condition, "failure_time_s"], errors="coerce"
    ).dropna()
    return float(fail.iloc[0]) if len(fail) else None


def _mark_failure(ax: plt.Axes, failure_s: float | None, label: bool = True) -> None:
    if failure_s is not None:
        ax.axvline(failure_s, **FAILURE_STYLE, label="silent failure" if label else None)


def _with_n(conds: list[str], data: list[np.ndarray]) -> list[str]:
    return [f"{c}\nn = {len(d)}" for c, d in zip(conds, data, strict=True)]


def participant_signals(
    study: Path, ok: pd.DataFrame, participant: int, out: Path, start_s: float = 75.0
) -> Path:
    """Gap, ego speed and pedal depression over time in each condition (paper figs. 4-6)."""
    conds = _conditions(ok, participant)
    fig, axes = plt.subplots(
        3, len(conds), figsize=(3.4 * len(conds), 5.6), squeeze=False, sharex=True, sharey="row"
    )
    for j, c in enumerate(conds):
        ego = read_table(_run(study, ok, participant, c), "ego")
        ego = ego[ego["t_s"] >= start_s]
        t = ego["t_s"]
        axes[0, j].plot(t, ego["gap_m"], color=CONDITION_COLOURS[c])
        axes[1, j].plot(t, ego["speed_mps"], color=CONDITION_COLOURS[c])
        axes[2, j].plot(
            t, ego["accelerator"], color=PEDAL_COLOURS["accelerator"], label="accelerator"
        )
        axes[2, j].plot(t, -ego["brake"], color=PEDAL_COLOURS["brake"], label="brake (drawn < 0)")
        for i in range(3):
            _mark_failure(axes[i, j], _failure_s(ok, c), label=i == 2)
        axes[0, j].set_title(c, color=CONDITION_COLOURS[c])
        axes[2, j].set_xlabel("time [s]")
    for i, label in enumerate(("gap [m]", "ego speed [m/s]", "pedal depression [-]")):
        axes[i, 0].set_ylabel(label)
    axes[2, -1].legend(loc="lower left")
    fig.suptitle(f"Participant {participant}: gap, speed and pedals from {start_s:g} s")
    return save_figure(fig, out)


def neighbour_speeds(
    study: Path, ok: pd.DataFrame, participant: int, out: Path, start_s: float = 75.0
) -> Path:
    """Speeds of the following car, the ego and the leading car (paper fig. 7)."""
    conds = _conditions(ok, participant)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.0), sharey=True)
    for c in conds:
        traj = read_table(_run(study, ok, participant, c), "trajectories")
        traj = traj[traj["t_s"] >= start_s]
        if traj.empty:
            continue  # the session ended before start_s
        speed = traj.pivot(index="t_s", columns="veh_id", values="speed_mps")
        speed.columns = speed.columns.astype(str)
        cols = {name: i for i, name in enumerate(speed.columns)}
        ego = traj[traj["is_ego"]].set_index("t_s")
        ego_id = str(ego["veh_id"].iloc[0])
        leader = ego["leader_id"].astype(str).reindex(speed.index)
        follower = traj[traj["leader_id"].astype(str) == ego_id].set_index("t_s")["veh_id"]
        follower = follower.astype(str).reindex(speed.index).ffill().bfill()
        idx, values = np.arange(len(speed)), speed.to_numpy()
        lead_v = values[idx, [cols[x] for x in leader]]
        fol_v = values[idx, [cols[x] for x in follower]]
        for ax, v in zip(axes, (fol_v, values[:, cols[ego_id]], lead_v), strict=True):
            ax.plot(speed.index, v, color=CONDITION_COLOURS[c], lw=0.7, label=c)
    failure = next((f for c in conds if (f := _failure_s(ok, c)) is not None), None)
    for ax, title in zip(axes, ("following car", "ego", "leading car"), strict=True):
        _mark_failure(ax, failure, label=ax is axes[0])
        ax.set_title(title)
        ax.set_xlabel("time [s]")
    axes[0].set_ylabel("speed [m/s]")
    if axes[0].lines:
        axes[0].legend(ncol=2)
    fig.suptitle(
        f"Participant {participant}: the ego and its neighbours (failure in haptic and automated)"
    )
    return save_figure(fig, out)


def _strip(ax: plt.Axes, i: int, values: np.ndarray, colour: str, marker: str = "o") -> None:
    """The individual values beside a box, jittered reproducibly."""
    if values.size:
        x = i + np.random.default_rng(i).uniform(-0.12, 0.12, values.size)
        ax.scatter(
            x, values, s=9, color=colour, alpha=0.75, marker=marker, zorder=4, edgecolors="none"
        )


def boxplots(metrics: pd.DataFrame, out: Path) -> Path:
    """Box plots per condition of the paper's stability and efficiency metrics (figs. 8-12).

    Boxes with every participant's value beside them. A jam still alive at the window's
    end has no lifetime, only a lower bound (the window length): those sessions are
    drawn as open triangles at that bound and left out of the lifetime box; the last
    panel shows the whole distribution, censored lifetimes included: the Kaplan-Meier
    share of jams still alive against time (crosses: censored).
    """
    conds = [c for c in PAPER_CONDITIONS if c in set(metrics["condition"])]
    fig, axes = plt.subplots(1, len(BOXES) + 1, figsize=(2.3 * (len(BOXES) + 1), 3.2))
    survival_ax, axes = axes[-1], axes[:-1]
    for ax, (key, label) in zip(axes, BOXES, strict=True):
        data, censored = [], []
        for c in conds:
            d = metrics[metrics["condition"] == c]
            v = pd.to_numeric(d[key], errors="coerce")
            alive = d["jam_dissipated"].astype("boolean").eq(False).fillna(False)
            cens = alive if key == "jam_lifetime_s" else v * 0 > 0
            data.append(v[~cens].dropna().to_numpy())
            censored.append(v[cens].dropna().to_numpy())
        ax.boxplot(
            data,
            positions=range(1, len(conds) + 1),
            widths=0.5,
            showfliers=False,
            medianprops={"color": "black"},
        )
        for i, (c, v, cv) in enumerate(zip(conds, data, censored, strict=True), start=1):
            _strip(ax, i, v, CONDITION_COLOURS[c])
            if cv.size:
                ax.scatter(
                    np.full(cv.size, i) + np.linspace(-0.15, 0.15, cv.size),
                    cv,
                    marker="^",
                    facecolors="none",
                    edgecolors=CONDITION_COLOURS[c],
                    s=18,
                    zorder=4,
                    label="censored: jam alive at the end"
                    if not ax.get_legend_handles_labels()[0]
                    else None,
                )
        n = [len(v) + len(cv) for v, cv in zip(data, censored, strict=True)]
        ax.set_xticks(
            range(1, len(conds) + 1), [f"{c}\nn = {k}" for c, k in zip(conds, n, strict=True)]
        )
        ax.set_ylabel(label)
        if key == "jam_lifetime_s" and any(cv.size for cv in censored):
            ax.legend(loc="center right", fontsize=6)
        if key == "jam_lifetime_s":
            _survival(survival_ax, conds, data, censored)
    fig.suptitle("Stability and efficiency per condition (one dot per participant)")
    return save_figure(fig, out)


def _survival(
    ax: plt.Axes, conds: list[str], ended: list[np.ndarray], censored: list[np.ndarray]
) -> None:
    """Kaplan-Meier curves of jam lifetime per condition, censored lifetimes marked."""
    for c, e, cv in zip(conds, ended, censored, strict=True):
        times = np.concatenate([e, cv])
        if not times.size:
            continue
        flags = np.concatenate([np.zeros(e.size, bool), np.ones(cv.size, bool)])
        t, surv = kaplan_meier(times, flags)
        ax.step(t, surv, where="post", color=CONDITION_COLOURS[c], label=c)
        if cv.size:  # a censored lifetime: the curve's value where it leaves the risk set
            at = surv[np.searchsorted(t, cv, side="right") - 1]
            ax.plot(cv, at, "+", color=CONDITION_COLOURS[c], ms=7)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("jam lifetime [s]")
    ax.set_ylabel("share of jams still alive")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="upper right")


def gap_after_failure(study: Path, ok: pd.DataFrame, out: Path, before_s: float = 30.0) -> Path:
    """Gap from ``before_s`` before the failure to the end, every participant, haptic and
    automated (paper fig. 13: from 450 s).

    The failure is the dashed line; a collision (the gap reaching 0) is a black cross;
    a gap below :data:`CLOSE_GAP_M` before the failure is a ring at its minimum.
    """
    conds = [c for c in FAILURE_CONDITIONS if c in set(ok["condition"])]
    fig, axes = plt.subplots(
        1, max(len(conds), 1), figsize=(4.6 * max(len(conds), 1), 3.2), squeeze=False, sharey=True
    )
    for ax, c in zip(axes[0], conds, strict=False):
        sessions = ok.loc[ok["condition"] == c, "participant"]
        failure = _failure_s(ok, c)
        from_s = failure - before_s if failure is not None else 0.0
        crashes = close = 0
        for k in sessions:
            ego = read_table(_run(study, ok, int(k), c), "ego")
            ego = ego[ego["t_s"] >= from_s]
            ax.plot(ego["t_s"], ego["gap_m"], lw=0.6, color=CONDITION_COLOURS[c], alpha=0.6)
            hit = ego[ego["gap_m"] <= 0.0]
            if len(hit):
                crashes += 1
                ax.scatter(
                    [hit["t_s"].iloc[0]],
                    [0.0],
                    **COLLISION_STYLE,
                    label="collision" if crashes == 1 else None,
                )
            before = ego[ego["t_s"] < failure] if failure is not None else ego.iloc[:0]
            if len(before) and before["gap_m"].min() < CLOSE_GAP_M:
                close += 1
                low = before.loc[before["gap_m"].idxmin()]
                ax.scatter(
                    [low["t_s"]],
                    [low["gap_m"]],
                    s=30,
                    facecolors="none",
                    edgecolors=OKABE_ITO["orange"],
                    zorder=5,
                    lw=1.2,
                    label=f"gap < {CLOSE_GAP_M:g} m before the failure" if close == 1 else None,
                )
        _mark_failure(ax, failure)
        ax.axhline(0.0, color="black", lw=0.5)
        ax.set_title(f"{c} (n = {len(sessions)}, {crashes} collisions)", color=CONDITION_COLOURS[c])
        ax.set_xlabel("time [s]")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right")
    axes[0, 0].set_ylabel("gap to the leader [m]")
    fig.suptitle("Gap around the silent failure, every participant")
    return save_figure(fig, out)


def min_gap_after_failure(metrics: pd.DataFrame, out: Path) -> Path:
    """Minimum gap in the 15 s after the failure, haptic and automated (paper fig. 14)."""
    conds = [c for c in FAILURE_CONDITIONS if c in set(metrics["condition"])]
    fig, ax = plt.subplots(figsize=(3.8, 3.2))
    gaps = pd.to_numeric(metrics["min_gap_after_failure_m"], errors="coerce")
    data = [gaps[metrics["condition"] == c].dropna().to_numpy() for c in conds]
    ax.boxplot(data, widths=0.5, showfliers=False, medianprops={"color": "black"})
    for i, (c, v) in enumerate(zip(conds, data, strict=True), start=1):
        _strip(ax, i, v[v > 0], CONDITION_COLOURS[c])
        if (v <= 0).any():
            ax.scatter(
                np.full((v <= 0).sum(), i),
                v[v <= 0],
                **COLLISION_STYLE,
                label="collision (gap reached 0)",
            )
    ax.set_xticks(range(1, len(conds) + 1), _with_n(conds, data))
    ax.axhline(0.0, color="black", lw=0.5)
    ax.set_ylabel("minimum gap after the failure [m]")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right")
    ax.set_title("Safety after the silent failure")
    return save_figure(fig, out)


def time_space(study: Path, ok: pd.DataFrame, participant: int, out: Path) -> Path:
    """Time-space diagram of the ring per condition: speed over position and time.

    A raster of 1 s x 1 m cells (:func:`_speed_field`), with the ego's front bumper as
    the black line: a stop-and-go wave is a dark band drifting backwards, as in the
    ring of Sugiyama et al. (2008).
    """
    conds = _conditions(ok, participant)
    fig, axes = plt.subplots(
        1, len(conds), figsize=(3.6 * len(conds), 3.4), squeeze=False, sharey=True
    )
    image, vmax = None, 0.0
    for ax, c in zip(axes[0], conds, strict=True):
        run = _run(study, ok, participant, c)
        info = read_json(run / "run.json")
        loop_m = float(info["ring_length_m"])
        traj = read_table(run, "trajectories")
        grid, t0, t1 = _speed_field(traj, loop_m, 1.0, 1.0)
        vmax = max(vmax, float(np.nanmax(grid)))
        image = ax.imshow(
            grid.T,
            origin="lower",
            aspect="auto",
            cmap="viridis",
            extent=(t0, t1, 0.0, loop_m),
            vmin=0.0,
            interpolation="nearest",
        )
        ego = traj[traj["is_ego"]]
        ego = ego[np.isclose(ego["t_s"] % 1.0, ego["t_s"].iloc[0] % 1.0, atol=1e-6)]
        pos = ego["ring_m"].to_numpy()
        pos = np.where(np.abs(np.diff(pos, prepend=pos[0])) > loop_m / 2, np.nan, pos)
        ax.plot(ego["t_s"], pos, color="black", lw=0.6, label="ego (front bumper)")
        _mark_failure(ax, info.get("failure_time_s"))
        ax.set_title(c, color=CONDITION_COLOURS[c])
        ax.set_xlabel("time [s]")
    for ax in axes[0]:
        if image is not None:
            ax.images[0].set_clim(0.0, vmax)
    axes[0, 0].set_ylabel("position on the ring [m]")
    failure_line = plt.Line2D([], [], **FAILURE_STYLE, label="silent failure")
    axes[0, 0].legend(
        handles=[*axes[0, 0].get_legend_handles_labels()[0], failure_line],
        loc="upper right",
        framealpha=0.9,
    )
    for ax in axes[0]:
        ax.grid(False)
    if image is not None:
        fig.colorbar(image, ax=axes[0, -1], label="speed [m/s]")
    fig.suptitle(f"Participant {participant}: time-space diagram of the ring")
    return save_figure(fig, out)


def lane_time_space(run: Path, out: Path, lane: int = 0, start_s: float | None = None) -> Path:
    """Time-space diagram of one lane of a highway session, or of the route of a session
    on a SUMO configuration's network (``metrics.route``, every lane, positions along it).

    Positions along the road: on a closed ring (``network.layout: ring``) from the cars'
    x-y (the ring is centred on the origin and starts at its bottom, counter-clockwise);
    on the on-ramp road its x (the main road runs along x from 0; the ramp's cars, off
    the main road's line, are left out). The speed field of :func:`_speed_field` over the
    cars in lane ``lane`` each second, the equipped cars' tracks thin black, and a dashed
    line where their chains take over (``start_s``).
    """
    info = read_json(run / "run.json")
    loop_m = float(info["road_length_m"])
    closed = info.get("layout") == "ring"
    traj = read_table(run, "trajectories", info)
    route = info.get("route_offsets_m")
    if route:  # a configuration's route (metrics.route): every lane of its edges
        edge = traj["lane"].astype(str).str.rpartition("_")[0]
        on = edge.isin(route)
        traj = traj[on].copy()
        traj["ring_m"] = edge[on].map(route).to_numpy() + traj["pos_m"].to_numpy()
        where = "along the route, every lane"
    else:
        traj = traj[traj["lane"].astype(str).str.rsplit("_", n=1).str[-1] == str(lane)].copy()
        where = f"{'on the ring' if closed else 'along the road'}, lane {lane}"
    if closed:
        radius = loop_m / (2.0 * np.pi)
        traj["ring_m"] = (np.arctan2(traj["y_m"], traj["x_m"]) + np.pi / 2) % (2 * np.pi) * radius
    elif not route:
        traj = traj[np.abs(traj["y_m"]) < 50.0]  # the main road (as the flow detector)
        traj["ring_m"] = traj["x_m"].clip(0.0, loop_m - 1e-6)
    # a car that changes lane leaves one lane's field and joins another's: per second, the
    # cars then in the lane
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    grid, t0, t1 = _speed_field(traj, loop_m, 2.0, 1.0, closed)
    image = ax.imshow(
        grid.T,
        origin="lower",
        aspect="auto",
        cmap="viridis",
        extent=(t0, t1, 0.0, loop_m),
        vmin=0.0,
        interpolation="nearest",
    )
    for _, car in traj[traj["is_ego"]].groupby("veh_id"):
        car = car[np.isclose(car["t_s"] % 1.0, car["t_s"].iloc[0] % 1.0, atol=1e-6)]
        pos = car["ring_m"].to_numpy()
        jump = np.abs(np.diff(pos, prepend=pos[0])) > 50.0  # wraps and lane changes
        ax.plot(car["t_s"], np.where(jump, np.nan, pos), color="black", lw=0.3)
    if start_s:
        ax.axvline(start_s, **FAILURE_STYLE, label="equipped cars' chains take over")
        ax.legend(loc="upper right", framealpha=0.9)
    ax.grid(False)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"position {where} [m]")
    fig.colorbar(image, ax=ax, label="speed [m/s]")
    ax.set_title(
        f"{info['scenario']['name']}: {100 * info['penetration']:g} % equipped "
        f"({info['scenario']['controller']['kind']}), seed {info['seed']}"
    )
    return save_figure(fig, out)


def _speed_field(
    traj: pd.DataFrame, loop_m: float, cell_m: float, dt_s: float, closed: bool = True
):
    """Speed on a (time, ring position) grid, every ``dt_s`` and ``cell_m``.

    Each cell takes the speed of the first car whose front bumper (``ring_m``) is at or
    ahead of it (the car driving over that stretch of road next): a continuous field in
    which a stop-and-go wave is a band, without the stripes of individual cars' bodies.
    The cars may differ from one sample to the next (a lane's, with lane changes). On an
    open road (``closed`` False) the cells ahead of the first car are empty.
    """
    t = traj["t_s"].to_numpy()
    t0 = float(t.min())
    k = np.rint((t - t0) / dt_s)
    sample = np.isclose((t - t0) / dt_s, k, atol=1e-6)
    rows = k[sample].astype(int)
    pos, v = traj["ring_m"].to_numpy()[sample], traj["speed_mps"].to_numpy()[sample]
    cells = np.arange(0.0, loop_m, cell_m)
    grid = np.full((rows.max() + 1, cells.size), np.nan)
    order = np.lexsort((pos, rows))
    rows, pos, v = rows[order], pos[order], v[order]
    bounds = np.searchsorted(rows, np.arange(rows.max() + 2))
    for i in range(rows.max() + 1):
        p, s = pos[bounds[i] : bounds[i + 1]], v[bounds[i] : bounds[i + 1]]
        if p.size:
            ahead = np.searchsorted(p, cells)
            grid[i] = s[ahead % p.size]
            if not closed:
                grid[i, ahead >= p.size] = np.nan
    return grid, t0, t0 + grid.shape[0] * dt_s


FIGURE_MAKERS = (
    "participant_signals",
    "neighbour_speeds",
    "boxplots",
    "gap_after_failure",
    "min_gap_after_failure",
    "time_space",
)
"""The report's figures, in its order."""


def _draw(
    name: str, study: Path, ok: pd.DataFrame, k: int, path: Path, pdf: bool
) -> tuple[str, str]:
    """Draw figure ``name`` into ``path`` (and its PDF if ``pdf``); ``(path, "")`` or
    ``("", the reason)``: a figure's data problem is reported, never fatal."""
    makers = {
        "participant_signals": lambda p: participant_signals(study, ok, k, p),
        "neighbour_speeds": lambda p: neighbour_speeds(study, ok, k, p),
        "boxplots": lambda p: boxplots(ok, p),
        "gap_after_failure": lambda p: gap_after_failure(study, ok, p),
        "min_gap_after_failure": lambda p: min_gap_after_failure(ok, p),
        "time_space": lambda p: time_space(study, ok, k, p),
    }
    try:
        with pdf_copies(pdf):
            return str(makers[name](path)), ""
    except NotKeptError:
        plt.close("all")
        return "", f"Figure {name} is not drawn: the sessions kept no trajectories (output.keep)."
    except Exception as err:
        plt.close("all")
        return "", f"Figure {name} could not be drawn: {type(err).__name__}: {err}"


def all_figures(
    study: Path,
    metrics: pd.DataFrame,
    workers: int = 2,
) -> tuple[dict[str, Path], list[str]]:
    """Every figure of the report, into ``study/figures``: name -> PNG path, and notes.

    The figures are drawn on ``workers`` forked processes at once (drawing them is most
    of an analysis; each figure is independent), each also as PDF within
    :func:`~hsc_cosim.analysis.style.pdf_copies`. A
    figure that cannot be drawn (a study without complete sessions of its kind) is left
    out with a note saying why; it never stops the report.
    """
    study = Path(study)
    fig_dir = study / "figures"
    ok = metrics[metrics["status"] == "ok"] if "status" in metrics else metrics
    if ok.empty:
        return {}, []
    k = representative(ok)  # verified by the analysis: not hashed again here
    pdf = pdf_wanted()  # the forked workers are told: a context does not cross a fork
    jobs = [(name, study, ok, k, fig_dir / f"{name}.png", pdf) for name in FIGURE_MAKERS]
    results = forked_map(_draw, jobs, workers)
    figures, notes = {}, []
    for name, (path, note) in zip(FIGURE_MAKERS, results, strict=True):
        if path:
            figures[name] = Path(path)
        else:
            notes.append(note)
    return figures, notes
