"""Open-road event counts from a run's record (pure: no SUMO)."""

from hsc_cosim.metrics.open_road import event_counts


def collision(t_s: float, collider: str, lane: str, **flag: bool) -> dict:
    return {"t_s": t_s, "collider": collider, "victim": "v", "lane": lane, **flag}


def test_a_collision_counts_by_the_colliders_group_as_the_session_knew_it(tmp_path):
    """The session flags each collider (``collider_equipped``): an equipped car that has
    no trajectory row (recorded every second, it left within one) counts as equipped;
    a run without the flag falls back on the rows' ``is_ego``."""
    info = {
        "kind": "sumocfg",
        "files": {},
        "sumo_collisions": [
            collision(50.0, "a", ":j_0", collider_equipped=True),  # no row of "a"
            collision(60.0, "b", ":j_1", collider_equipped=False),
            collision(70.0, "c", "e_0", collider_equipped=False),
        ],
    }
    warnings: list[str] = []
    got = event_counts(tmp_path, info, {}, 10.0, warnings)
    assert got["equipped_junction_collisions"] == 1 and got["junction_collisions"] == 1
    assert got["collisions"] == 3  # the plain ones (b, c) and the equipped one at a junction
    assert got["emergency_brakings"] is None and warnings  # no log: unknown, never zero
    for c in info["sumo_collisions"]:
        del c["collider_equipped"]
    old = event_counts(tmp_path, info, {"a": True, "b": False}, 10.0, [])
    assert old["equipped_junction_collisions"] == 1 and old["junction_collisions"] == 1
    assert event_counts(tmp_path, info, {}, 10.0, [])["equipped_junction_collisions"] == 0
