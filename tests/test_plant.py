"""The emulator's cell physics on its own (the plant's real pybullet world): the input belt
indexes the line's pieces to the station and the vision reports them; a flushed piece falls
into the reject chute; the bellows' load cell; the seal's tolerances and holes; the output
conveyor carries blanks away."""

from __future__ import annotations

import math

import numpy as np
import pybullet
import pytest

from twin.arm.ik import ik_closed_form
from twin.emulator.feeder import Feeder, StreamSettings
from twin.emulator.plant import Plant
from twin.layout import load_layout
from twin.link.protocol import BeltMode, PieceKind

DOWN = -math.pi / 2
LAYOUT = load_layout()
TOP = LAYOUT.belt.top


@pytest.fixture
def plant():
    world = Plant(layout=LAYOUT)
    yield world
    world.close()


def hold_cup(plant: Plant, model, x: float, y: float, z: float,
             steps: int = 300) -> np.ndarray:
    """Put the cup's lip at (x, y, z) pointing down and hold it there; returns the joints."""
    q = ik_closed_form(model, (x, y, z), DOWN, near=model.pose("home")).joints
    plant.set_joints(q)
    for _ in range(steps):
        plant.step(q, braked=False)
    return q


def run(plant: Plant, steps: int, feeder: Feeder | None = None) -> None:
    for _ in range(steps):
        if feeder is not None:
            feeder.step()
        plant.step(None, braked=True)


def test_the_belt_indexes_a_piece_to_the_station_and_the_vision_reports_it(plant):
    feeder = Feeder(plant, StreamSettings(count=2, seed=4, scrap=0.0, unknown=0.0))
    plant.belt_mode = BeltMode.INDEX
    assert feeder.report() is None
    run(plant, 200, feeder)
    assert feeder.fed == 1  # one piece at a time on the belt
    assert feeder.report() is None  # still on its way
    run(plant, 3500, feeder)
    body = plant.station_piece()
    assert body is not None and plant.part_present() and feeder.fed == 1
    position, yaw = plant.piece_pose(body)
    assert LAYOUT.pick_station[0] <= position[0] < LAYOUT.pick_station[0] + 0.01
    report = feeder.report()
    piece = plant.pieces[body]
    assert report.part_id == piece.id == 1001 and report.kind == PieceKind.BLANK
    assert math.hypot(report.x - position[0], report.y - position[1]) < 0.002
    assert report.size == pytest.approx(piece.size, abs=0.002)
    turn = (report.yaw - yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4  # a square's turn
    assert abs(turn) < 0.02


def test_a_piece_on_the_floor_under_the_belt_s_end_does_not_stop_the_line(plant):
    """A piece flushed off the belt's end lies on the floor under it (within the belt's
    footprint, 0.7 m down): the line lays the next piece down all the same (it waited for
    ever, and a scenario's cell with it, after two flushed pieces fell there)."""
    feeder = Feeder(plant, StreamSettings(count=2, seed=4, scrap=0.0, unknown=0.0))
    belt = LAYOUT.belt
    end = belt.center[0] + belt.half_extents[0] - 0.04
    plant.spawn_part(end, belt.center[1])
    body = max(plant.pieces)
    pybullet.resetBasePositionAndOrientation(body, (end, belt.center[1], LAYOUT.floor_z + 0.005),
                                             (0, 0, 0, 1), physicsClientId=plant.client)
    run(plant, 50)
    assert plant.where(body) == "floor"
    plant.belt_mode = BeltMode.INDEX
    run(plant, 20, feeder)
    assert feeder.fed == 1
    run(plant, 20, feeder)
    assert feeder.fed == 1  # and the piece it laid down holds the next back


def test_the_line_numbers_on_across_restarts_with_its_counter_file(plant, tmp_path, capfd):
    """A real line's numbering does not start again when the twin restarts: with a counter
    file the next feeder goes on where the last one stopped (it started at 1001 each time,
    and every piece after a restart was one the record had finished already). A file that
    holds no id is said and numbering starts from the first id."""
    counter = tmp_path / "line-counter"
    settings = StreamSettings(count=3)
    first = Feeder(plant, settings, counter)
    for _ in range(2):
        first._lay_down()
    assert [p.id for p in first.log] == [1001, 1002] and counter.read_text() == "1003\n"
    again = Feeder(plant, settings, counter)
    again._lay_down()
    assert [p.id for p in again.log] == [1003] and counter.read_text() == "1004\n"
    assert Feeder(plant, settings).first_id == 1001  # no file: the stream's own
    counter.write_text("12x\n")
    assert Feeder(plant, settings, counter).first_id == 1001
    assert "holds '12x', not an id" in capfd.readouterr().err


def test_the_piece_stream_is_the_same_for_a_seed_however_often_the_vision_looks(plant):
    """A test's seed names its pieces: vision noise must not shift the stream's draws."""
    station = LAYOUT.pick_station
    plant.spawn_part(station[0], station[1], 0.06, 0.01)
    run(plant, 300)
    settings = StreamSettings(count=5, seed=11, holed=0.5)
    quiet, watched = Feeder(plant, settings), Feeder(plant, settings)
    for _ in range(settings.count):
        quiet._lay_down()
        for _ in range(7):
            assert watched.report() is not None
        watched._lay_down()
    describe = [(p.size, p.thickness, p.kind, p.hole) for p in quiet.log]
    assert describe == [(p.size, p.thickness, p.kind, p.hole) for p in watched.log]
    assert quiet.unreadable == watched.unreadable


def test_a_flushed_piece_falls_into_the_reject_chute(plant):
    body = plant.spawn_part(0.0, 0.9, 0.06, 0.01)
    plant.belt_mode = BeltMode.FLUSH
    run(plant, 4000)
    assert plant.where(body) == "floor" and not plant.part_present()


def test_the_load_cell_reads_the_bellows_spring(plant, model):
    plant.spawn_part(0.0, 0.9, 0.1, 0.01)  # top at TOP + 0.01
    hold_cup(plant, model, 0.0, 0.9, TOP + 0.02)
    assert plant.contact_force() == 0.0  # 10 mm above the piece
    for compression in (0.002, 0.004, 0.008):
        hold_cup(plant, model, 0.0, 0.9, TOP + 0.01 - compression)
        assert plant.contact_force() == pytest.approx(LAYOUT.cup.rate * compression, rel=0.1)


@pytest.mark.parametrize("size, hole, offset, seals", [
    (0.10, 0.0, 0.0, True),
    (0.10, 0.0, 0.035, True),  # the lip 0 mm over the edge: inside the tolerance
    (0.10, 0.0, 0.041, False),  # 6 mm over: it leaks
    (0.12, 0.003, 0.0, False),  # the hole under the cup
    (0.12, 0.003, 0.02, True),  # beside the hole (the sequencer's search)
    (0.04, 0.003, 0.006, False),  # a small holed piece: no point beside the hole
])
def test_the_cup_seals_only_on_the_piece_within_tolerance(plant, model, size, hole, offset,
                                                          seals):
    plant.spawn_part(0.0, 0.9, size, 0.01, hole=hole)
    q = hold_cup(plant, model, offset, 0.9, TOP + 0.01 - 0.003)  # 3 mm into the bellows
    plant.pump = True
    for _ in range(500):
        plant.step(q, braked=False)
    if seals:
        assert plant.pressure_kpa < -60.0 and plant.held is not None
    else:
        assert -10.0 < plant.pressure_kpa < -3.0 and plant.held is None


def test_the_output_conveyor_carries_blanks_away(plant):
    x, y = LAYOUT.output.spot
    body = plant.spawn_part(0.0, 0.9, 0.08, 0.01, piece_id=77)
    top = LAYOUT.output.box.top  # the piece is put down on the output conveyor, as the arm would
    pybullet.resetBasePositionAndOrientation(body, (x, y, top + 0.006), (0, 0, 0, 1),
                                             physicsClientId=plant.client)
    run(plant, 200)
    assert plant.where(body) == "output"
    travel = (LAYOUT.output.box.center[1] + LAYOUT.output.box.half_extents[1] - y) / \
        LAYOUT.output.speed
    run(plant, int(1000 * travel) + 500)
    assert plant.delivered == [77] and body not in plant.pieces
    assert np.isfinite(plant.pressure_kpa)


def test_only_the_brakes_or_powered_drives_hold_the_arm_and_steps_against_a_brake_are_lost(
        plant, model):
    q = model.pose("home")
    plant.set_joints(q)
    for _ in range(100):
        plant.step(None, braked=True)
    rest, _ = plant.joint_state()
    for _ in range(3000):  # drives off, brakes on: held where it was, without creeping
        plant.step(None, braked=True)
    held, _ = plant.joint_state()
    assert np.max(np.abs(held - q)) < 1e-3
    assert np.max(np.abs(held - rest)) < 2e-5  # (a velocity motor alone: 0.45 mrad on j4)
    ahead = q + np.array([0.0, 0.2, 0.0, 0.0])
    for _ in range(200):  # steps sent while the brakes hold move nothing
        plant.step(ahead, braked=True)
    assert np.max(np.abs(plant.joint_state()[0] - q)) < 1e-3
    for _ in range(500):  # released, the drives hold where the joints are: the steps lost
        plant.step(ahead, braked=False)
    assert np.max(np.abs(plant.joint_state()[0] - q)) < 1e-3
    for k in range(500):  # and later steps move them from there (a ramp the rotor follows)
        plant.step(ahead + np.array([0.1 * min(1.0, (k + 1) / 250), 0.0, 0.0, 0.0]),
                   braked=False)
    assert plant.joint_state()[0][0] == pytest.approx(q[0] + 0.1, abs=2e-3)
    before, _ = plant.joint_state()
    for _ in range(300):  # nothing holds it: drives off, brakes released (0.3 s)
        plant.step(None, braked=False)
    sagged = plant.joint_state()[0] - before
    assert np.max(np.abs(sagged[1:])) > 0.05  # a pitch joint falls under gravity


def test_the_cups_ray_is_cast_only_where_it_can_meet_something_and_finds_the_same(model,
                                                                                  monkeypatch):
    """A descent onto a piece (30 mm off its centre), a seal and a lift: what is under the
    cup, the vacuum and the joints, step by step, are the same whether the ray is cast every
    step or only when its bounds overlap a body's (twin/emulator/plant.py `_may_meet`); high
    above, it is not cast."""
    import twin.emulator.plant as plant_module

    cast = {"count": 0}
    ray = pybullet.rayTest

    def counted(*args, **kwargs):
        cast["count"] += 1
        return ray(*args, **kwargs)

    monkeypatch.setattr(pybullet, "rayTest", counted)
    heights = [*np.linspace(TOP + 0.3, TOP + 0.007, 40), *np.linspace(TOP + 0.007, TOP + 0.3, 40)]
    poses = [ik_closed_form(model, (0.03, 0.9, z), DOWN, near=model.pose("home")).joints
             for z in heights]

    def trace() -> list:
        world = Plant(layout=LAYOUT)
        try:
            world.spawn_part(0.0, 0.9, 0.1, 0.01)
            world.set_joints(poses[0])
            cast["count"], out = 0, []
            for k, q in enumerate(poses):
                world.pump = k >= 40  # on at the bottom, held there 0.5 s, then lifted
                steps = 500 if k == 40 else 25
                for n in range(steps):  # (from the last pose: a ramp the steppers follow)
                    share = min(1.0, (n + 1) / 25)
                    world.step(poses[k - 1] + share * (q - poses[k - 1]) if k else q,
                               braked=False)
                    out.append((world._cup, world.pressure_kpa, world.joint_values()))
            return [out, cast["count"]]
        finally:
            world.close()

    skipping, skipped = trace()
    monkeypatch.setattr(plant_module, "RAY_MARGIN", math.inf)  # never skipped
    every, all_cast = trace()
    assert skipping == every
    assert all_cast == len(every) and skipped < all_cast - 400  # (1,884 of 2,475 cast)
    assert any(cup is not None for cup, _, _ in every)  # it met the piece ...
    assert min(p for _, p, _ in every) < -60.0 and every[-1][1] < -60.0  # sealed, lifted
