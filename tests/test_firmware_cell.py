"""The whole system on the firmware: `armtwin serve --firmware` runs the seed's joint move and
line over REST in real time, and the cell sorts ten pieces in lockstep on a virtual clock
(tests/test_cell.py's rig), every one accounted for, with the very ELF on a simulated
ATmega2560 in place of the Python controller model."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.seed import SEED_P2, SEED_P3, SEED_PITCH
from twin.cell.ledger import Ledger
from twin.description import load_model
from twin.emulator.feeder import StreamSettings

from .firmware_host import firmware_elf
from .served import serve_for_tests, wait_for
from .test_cell import Rig

ADMIN = "admin-token-for-the-firmware-tests-0123"


def finished(api: httpx.Client, motion_id: int) -> dict:
    """The twin's state once motion `motion_id` has ended."""
    return wait_for(api, "/twin/state", lambda s: s["motion"] and s["motion"]["id"] == motion_id
                    and s["motion"]["outcome"] != "running", 20.0)


def test_the_seed_joint_move_and_line_through_armtwin_serve(tmp_path):
    model = load_model()
    for base, _, _ in serve_for_tests(tmp_path, ADMIN, "--firmware", str(firmware_elf()),
                                      "--pieces", "0"):
        with httpx.Client(base_url=f"{base}/api/v1", timeout=15,
                          headers={"Authorization": f"Bearer {ADMIN}"}) as api:
            api.headers["X-Lease"] = api.post("/lease").json()["id"]
            assert api.post("/motion/enable").json()["result"] == "enabled"
            q = np.array(api.get("/twin/state").json()["q_command"])
            q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q).joints
            to_p2 = api.post("/trajectories", json={
                "kind": "joint", "start": {"current": True},
                "goal": {"joints": q2.tolist()}}).json()
            moved = api.post("/motion/execute", json={"plan_id": to_p2["id"]}).json()["result"]
            done = finished(api, moved)
            assert done["motion"]["outcome"] == "succeeded", done["motion"]
            assert np.linalg.norm(np.array(done["tool"]) - SEED_P2) < 1e-3
            line = api.post("/trajectories", json={
                "kind": "line", "start": {"current": True}, "goal": {"point": list(SEED_P3)},
                "timing": "constant", "duration": 3.0}).json()
            drawn = api.post("/motion/execute", json={"plan_id": line["id"]}).json()["result"]
            done = finished(api, drawn)
            assert done["motion"]["outcome"] == "succeeded", done["motion"]
            assert np.linalg.norm(np.array(done["tool"]) - SEED_P3) < 1e-3
            assert max(done["motion"]["worst_error"]) < 0.025  # rad: half the path tolerance
            assert not done["faults"] and done["link"]["crc_errors"] == 0


@pytest.mark.lockstep
@pytest.mark.timeout(900)
def test_ten_pieces_sorted_on_the_firmware(tmp_path, model):
    rig = Rig(tmp_path, model, StreamSettings(count=10, seed=5), firmware=firmware_elf())
    try:
        rig.cell.start()
        rig.operate(10, 800)
        truth = rig.emulator.command(cmd="pieces")
        metrics = rig.cell.status().metrics
    finally:
        rig.close()
    fed = {p["id"]: p for p in truth["fed"]}
    where = {p["id"]: p["where"] for p in truth["pieces"]}
    assert len(fed) == 10 and metrics.counts["in_cell"] == 0
    assert metrics.counts["placed"] + metrics.counts["scrapped"] == 10
    book = Ledger(tmp_path / "cell.db")
    records = {r.id: r for r in book.history(limit=100)}
    book.close()
    assert set(records) == set(fed)  # every piece that entered is accounted for
    for piece_id, record in records.items():
        if record.status == "placed":
            assert fed[piece_id]["kind"] == "blank"  # no scrap reaches the output
            assert piece_id in truth["delivered"] or where.get(piece_id) == "output"
        else:
            assert record.status == "scrapped"
            assert where[piece_id] == record.rack or record.destination == "reject chute"
    print(f"\nten pieces on the firmware: {metrics}; operator answers {dict(rig.answers)}")
