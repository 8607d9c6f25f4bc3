"""Equipped cars in a researcher's own SUMO script: a step listener.

SUMO's convention for plugins is a step listener (``traci.addStepListener``; its own
platooning plugin, simpla, is loaded into a user's script this way): the script starts
SUMO (libsumo or TraCI) and steps it; after each step the listener seats the equipped
cars that departed (the scenario's ``equipped`` types and classes, its ``penetration``
drawn per vehicle id), senses, advances their chains and sets their speeds, as
:func:`hsc_cosim.session.engine.step_loop` does in a session of ours. Every car is recorded
as a session records it (``output.recording``: every second by default, at the steps
SUMO's FCD device writes from the simulation's begin; every step with ``all``);
:meth:`EquippedCars.close` writes the run directory as a session does
(``trajectories.parquet``, ``metrics.json``, ``run.json`` last).

Examples
--------
>>> import libsumo
>>> from hsc_cosim.session.listener import EquippedCars
>>> libsumo.start(["sumo", "-c", "my.sumocfg"])  # doctest: +SKIP
>>> cars = EquippedCars("my.sumocfg", "results/mine", {"penetration": 0.1})  # doctest: +SKIP
>>> libsumo.addStepListener(cars)  # doctest: +SKIP
>>> for _ in range(3600):  # doctest: +SKIP
...     libsumo.simulationStep()
>>> cars.close()  # doctest: +SKIP
>>> libsumo.close()  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hsc_cosim.models.chain import Chain
from hsc_cosim.scenario.open_road import SumocfgScenario
from hsc_cosim.scenario.sumocfg import SumoConfig, input_digests, read_sumocfg
from hsc_cosim.session.engine import Fleet, LoopState, Stepper
from hsc_cosim.session.open_road import equipping, recording_entry
from hsc_cosim.session.record import RunRecord, network_entry, record_bridge, write_signals
from hsc_cosim.session.recording import open_road_table
from hsc_cosim.storage.rundir import RUN_TREE, claimed
from hsc_cosim.sumo.bridge import SPEED_MODE_RULES, StepListener, SumoBridge

BATCH_ROWS = 200_000  # trajectory rows written at once


class EquippedCars(StepListener):
    """The equipped cars of a ``sumocfg`` scenario in a simulation a script steps.

    Parameters
    ----------
    scenario : str or PathLike
        A ``kind: sumocfg`` scenario file, or the ``.sumocfg`` the script runs (its
        network gives the lanes that end).
    out : str or PathLike
        The run directory (refused if it holds a run, unless ``force``).
    settings : mapping, optional
        Scenario keys as ``--set`` takes them, recorded in ``run.json``.
    law : object, optional
        A target-speed law's class (built with ``controller.params``) or instance: the
        equipped cars' controller (:mod:`hsc_cosim.models.plugins`).

    Raises
    ------
    hsc_cosim.scenario.schema.ScenarioError
        The scenario cannot be used, or its ``step_length_s`` is not the simulation's.
    hsc_cosim.sumo.bridge.SumoError
        No simulation is running.
    """

    def __init__(
        self,
        scenario: str | os.PathLike,
        out: str | os.PathLike,
        settings: Mapping[str, object] | None = None,
        force: bool = False,
        law: object | None = None,
    ) -> None:
        from hsc_cosim.models.plugins import given
        from hsc_cosim.scenario.load import with_law

        if law is None:
            self._open(scenario, out, settings, force)
        else:
            with given(law) as name:  # the chain holds the law once it is built
                self._open(scenario, out, with_law(settings, name), force)

    def _open(self, scenario, out, settings, force: bool) -> None:
        from hsc_cosim.models.plugins import check_scenario
        from hsc_cosim.scenario.load import load_scenario, settings_overrides
        from hsc_cosim.scenario.schema import ScenarioError

        ovs = settings_overrides(settings)
        scn, overrides = load_scenario(scenario, *ovs), [str(ov) for ov in ovs]
        if scn.kind != "sumocfg":
            raise ScenarioError(f"{scenario}: a step listener takes a sumocfg scenario")
        check_scenario(scn)
        bridge = SumoBridge.attached(equipping(scn), SPEED_MODE_RULES)
        if abs(bridge.step_length_s - scn.step_length_s) > 1e-9:
            raise ScenarioError(
                f"{scenario}: step_length_s {scn.step_length_s:g} s, but the "
                f"simulation steps {bridge.step_length_s:g} s"
            )
        self.out = Path(out)
        cfg = read_sumocfg(scn.sumocfg)
        self._claim = claimed(self.out, RUN_TREE, force, "run", reentrant=False)
        self._claim.__enter__()  # released by close()
        try:
            self._start(scn, overrides, cfg, bridge)
        except BaseException:
            self._claim.__exit__(None, None, None)
            raise

    def _start(
        self, scn: SumocfgScenario, overrides: list[str], cfg: SumoConfig, bridge: SumoBridge
    ) -> None:
        """Everything else the listener holds (its directory is claimed)."""
        from hsc_cosim.session.open_road import OpenRoad

        net = cfg.inputs["net-file"][0]
        self.record = RunRecord(
            self.out,
            scn,
            overrides,
            kind="sumocfg",
            listener=True,
            bare=False,
            seed=scn.seed,
            penetration=scn.penetration,
            condition=scn.condition,
            driver="synthetic",
            inputs=input_digests(cfg),
            sumocfg={"file": str(cfg.path), "stepped_by": "script"},
            network=network_entry(self.out, net),
        )
        self.info = self.record.info
        self.info["recording"] = recording_entry(scn)
        self.every = round(scn.recording_period_s / scn.step_length_s)  # steps between rows
        self.bridge, self.scn = bridge, scn
        self.road = OpenRoad(scn, net, scn.metrics.route, bridge, self.info)
        self.fleet = Fleet(Chain(scn, scn.max_equipped), sync_speed=True, track_limits=True)
        self.state = LoopState(ended_by="script_end")
        self.stepper = Stepper(bridge, self.road, self.fleet, self.state)
        bridge.watch_signals()
        self.k = 0
        self.rows: list[tuple] = []
        self.n_rows = self._written = 0  # rows recorded, rows in the file
        self._writer = None
        self._last_s = -math.inf  # SUMO's time at the last step
        self.closed = False

    def setID(self, ID: int) -> None:
        """SUMO's step manager numbers the listener as it adds it
        (``addStepListener``): a second add, which would drive every car twice a step and
        record every row twice, or one after :meth:`close`, is refused
        (``RuntimeError``) and the listener is not added again."""
        if self.closed:
            raise RuntimeError(
                f"{self.out}: this step listener is closed (its run is "
                "written): attach a new EquippedCars"
            )
        if getattr(self, "_ID", None) is not None:
            raise RuntimeError(
                f"{self.out}: this step listener is already added (listener "
                f"{self._ID}): added twice it would drive every car twice "
                "a step"
            )
        super().setID(ID)

    def step(self, t: float = 0) -> bool:
        """After each of the script's steps: seat and free cars, record every car (each
        recording period), advance the equipped cars' chains and set their speeds for the
        next step. Once closed it does nothing and asks SUMO's step manager to remove it
        (False: SUMO's convention); called twice at one SUMO time it raises
        ``RuntimeError``."""
        if self.closed:
            return False
        now = self.bridge.time_s()
        if now <= self._last_s + 1e-9:
            raise RuntimeError(
                f"{self.out}: the step listener was called twice at "
                f"t = {now:g} s (is it stepped twice a step?)"
            )
        self._last_s = now
        self.road.traffic(self.fleet, *self.bridge.stepped())
        dt_s = self.bridge.step_length_s  # the state read is FCD's of time now - dt_s
        if round((now - dt_s - self.bridge.begin_s) / dt_s) % self.every == 0:
            ids, *cols = self.bridge.every_car()
            self.rows.append((now, ids, *cols))
            self.n_rows += len(ids)
            if self.n_rows - self._written >= BATCH_ROWS:
                self._flush()
        self.stepper.advance(self.k, now)
        self.k += 1
        return True

    def cleanUp(self) -> None:
        """Called when the listener is removed (``removeStepListener``): :meth:`close`."""
        self.close()

    def _close_table(self) -> list[str]:
        """The rows still held written, the table closed; its name (none without rows)."""
        self._flush()
        if self._writer is None:
            return []
        self._writer.close()
        return ["trajectories.parquet"]

    def _flush(self) -> None:
        import pyarrow.parquet as pq

        if not self.rows:
            return
        equipped = self.road.equipped
        n = [len(r[1]) for r in self.rows]
        ids = [v for r in self.rows for v in r[1]]
        is_ego = [v in equipped for v in ids]
        self.road.recorded.update(v for v, e in zip(ids, is_ego, strict=True) if e)
        col = [
            np.concatenate([np.asarray(r[i], dtype=float) for r in self.rows]).astype(np.float32)
            for i in (2, 3, 4, 5, 7)
        ]  # as SUMO's FCD output: 32-bit floats
        table = open_road_table(
            {
                "t_s": np.repeat([r[0] for r in self.rows], n),
                "veh_id": ids,
                "is_ego": is_ego,
                "x_m": col[0],
                "y_m": col[1],
                "speed_mps": col[2],
                "accel_mps2": col[3],
                "lane": [x for r in self.rows for x in r[6]],
                "pos_m": col[4],
            }
        )
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.out / "trajectories.parquet", table.schema)
        self._writer.write_table(table)
        self._written += table.num_rows
        self.rows.clear()

    def close(self) -> dict:
        """Detach from the simulation and write the run directory (what was recorded),
        ``run.json`` last; return the metrics
        (:func:`hsc_cosim.metrics.open_road.network_metrics`). Call it before closing the
        simulation; a second call does nothing.

        Mid-run, the simulation goes on without the equipped cars: every car the listener
        drove is SUMO's again at once (speed mode 31, SUMO's own speed), as a car that
        teleports is, and the listener does nothing more (SUMO's step manager removes it
        at its next step, :meth:`step`).
        """
        from hsc_cosim.metrics.open_road import open_road_metrics

        if self.closed:
            return {}
        self.closed = True
        record, info = self.record, self.info
        info["equipped_released"] = self.bridge.release_all()
        with record.ending():
            record.write(
                self._close_table, lambda: write_signals(self.out, self.bridge, self.road.equipped)
            )
            info |= {
                "trajectory_rows": self.n_rows,
                "equipped_unrecorded": self.road.unrecorded(),
                "safety_interventions": self.fleet.safety_interventions(),
            }
            record.write(lambda: record_bridge(info, self.bridge, close=False))  # the script's SUMO
            try:
                return record.finish(
                    self.state.ended_by,
                    open_road_metrics,
                    end_time_s=self.state.end_time_s or 0.0,
                    ego_contacts=self.state.contacts,
                ).metrics
            finally:
                self._claim.__exit__(None, None, None)
