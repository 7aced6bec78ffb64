"""Where :func:`samara_cli.pipeline.run_flight` estimates the input delay (the markers table's
summary, :class:`samara_cli.steps.IngestFinish`): from the run's own kinematics table after the
velocity stage (a flight the estimate reads whole), or on a second thread beside the pose stage
(a long log, whose estimate reads only the frames around the input's changes). Either way the
same tables as the stage commands one after the other.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from samara_cli import steps
from samara_cli.table import Table

__all__ = ["delay_from_kinematics", "pose_beside"]


def delay_from_kinematics(markers: Table, finish: steps.IngestFinish,
                           finish_ingest: Callable[[Table, float | None], None], pose: Callable[[Table], Table],
                           velocity: Callable[[Table], Table], parse_s: float,
                           hand_pose: Callable[[Table, float], None]) -> tuple[list[Table], tuple[float, float]]:
    """The pose and kinematics tables and their wall seconds, then ``finish_ingest`` with the
    final markers table, its input delay estimated from those kinematics (``parse_s`` plus the
    estimate's seconds). When the pose or the velocity fails, the markers table (and the pose
    table, to ``hand_pose`` with its seconds) are still completed and handed on first, as the
    stage chain leaves them on disk -- the estimate then computes its own, failing the same
    way -- and the error is raised."""
    t1 = time.perf_counter()
    try:
        pose_out = pose(markers)
    except BaseException:
        finish_ingest(finish(), None)
        raise
    t2 = time.perf_counter()
    try:
        kin_out = velocity(pose_out)
    except BaseException:
        finish_ingest(finish(), None)
        hand_pose(pose_out, t2 - t1)
        raise
    t3 = time.perf_counter()
    done_markers = finish(kinematics=kin_out)
    finish_ingest(done_markers, parse_s + time.perf_counter() - t3)
    return [pose_out, kin_out], (t2 - t1, t3 - t2)


def pose_beside(markers: Table, finish: Callable[[], Table], finish_ingest: Callable[[Table, float], None],
                 pose: Callable[[Table], Table], parse_s: float) -> tuple[Table, float]:
    """The pose stage's table and its wall seconds, computed while ``finish`` (the ingest's
    input-delay estimate, which reads the same columns) runs on a second thread; then
    ``finish_ingest`` with the final markers table and the ingest's seconds: ``parse_s`` plus
    the estimate's time beyond the pose's (the stages' seconds still add up to the flight's).
    When the pose fails, the markers table is still completed and handed on first (the stage
    chain leaves it on disk), then the pose's error is raised."""
    def timed() -> tuple[Table, float]:
        out = finish()
        return out, time.perf_counter()

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="samara-ingest") as ex:
        fut = ex.submit(timed)
        t1 = time.perf_counter()
        try:
            out = pose(markers)
        except BaseException:
            done_markers, t_done = fut.result()
            finish_ingest(done_markers, parse_s + max(0.0, t_done - time.perf_counter()))
            raise
        t2 = time.perf_counter()
        done_markers, t_done = fut.result()
        finish_ingest(done_markers, parse_s + max(0.0, t_done - t2))
    return out, t2 - t1
