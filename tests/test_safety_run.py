"""``footfall run --fault ...``: every injected fault is detected, damping follows within 10 ms,
the report and the summary name it, and the CLI exits 3. Frame loss of 5 % is walked through.

The default run takes each kind once (on the backend where it is cheapest to show); the slow
suite runs every kind on both bus backends (Pegasus over ``can-virtual``, HyQ over
``ethercat-udp``)."""
import json
import re

import pytest

from footfall.runner import RunOptions, UserError, run

FAST = [  # (kind spec, robot, backend)
    ("nan-command:joint=RF_HFE:at=0.3", "pegasus", "can-virtual"),
    ("nan-joint:joint=LH_KFE:at=0.3", "hyq", "ethercat-udp"),
    ("gyro-spike:at=0.3:for=0.2", "pegasus", "can-virtual"),
    ("over-temperature:joint=RH_HFE:at=0.3", "hyq", "ethercat-udp"),
    ("stall:at=0.3:ms=1200", "pegasus", "can-virtual"),
    ("motor-silent:joint=LF_KFE:at=0.3", "hyq", "ethercat-udp"),
    ("forged-reply:joint=RF_KFE:at=0.3", "pegasus", "can-virtual"),
    ("second-commander:joint=LF_HFE:at=0.3", "hyq", "ethercat-udp"),
]
KINDS = [k for k, _r, _b in FAST]
WORDS = {"nan-command": "non-finite command", "nan-joint": "non-finite", "gyro-spike": "gyro",
         "over-temperature": "temperature", "stall": "watchdog", "motor-silent": "no reply|not answer",
         "forged-reply": "answer|forged", "second-commander": "second|another"}


def _run_fault(spec, robot, backend, duration=2.5):
    return run(RunOptions(robot=robot, backend=backend, goal=None, duration=duration, faults=[spec],
                          progress=False))


def _check_latched(r, spec):
    kind = spec.split(":")[0]
    s = r["safety"]
    assert s["latched"], (spec, r["reason"])
    assert r["reason"].startswith("safety: "), r["reason"]
    assert re.search(WORDS[kind], s["reasons"][0], re.I), (spec, s["reasons"])
    assert s["fault_onset_s"] is not None and abs(s["fault_onset_s"] - 0.3) < 0.01, s
    assert 0.0 <= s["fault_to_damping_ms"] <= 10.0, s
    assert not r["success"]


@pytest.mark.parametrize("spec,robot,backend", FAST)
def test_injected_fault_latches_damping_within_10_ms(spec, robot, backend):
    _check_latched(_run_fault(spec, robot, backend), spec)


@pytest.mark.slow
@pytest.mark.parametrize("spec", KINDS)
@pytest.mark.parametrize("robot,backend", [("pegasus", "can-virtual"), ("hyq", "ethercat-udp")])
def test_every_fault_on_both_bus_backends(spec, robot, backend):
    _check_latched(_run_fault(spec, robot, backend), spec)


def test_frame_loss_of_5_percent_is_walked_through():
    r = run(RunOptions(robot="pegasus", backend="can-virtual", goal=(0.9, 0.0), faults=["frame-loss:pct=5:at=0"],
                       progress=False))
    assert r["success"], r["reason"]
    assert not r["safety"]["latched"]
    assert r["bus"]["missing"] > 0  # the loss was real


@pytest.mark.slow
def test_frame_loss_of_5_percent_on_ethercat_is_walked_through():
    r = run(RunOptions(robot="hyq", backend="ethercat-udp", goal=(1.0, 0.0), faults=["frame-loss:pct=5:at=0"],
                       progress=False))
    assert r["success"], r["reason"]
    assert not r["safety"]["latched"]


@pytest.mark.parametrize("spec,word", [("nan", "unknown kind"), ("stall:ms=-1", "ms=-1"),
                                       ("nan-joint:joint=XX_KFE", "joint 'XX_KFE'"),
                                       ("frame-loss:pct=200", "pct=200"), ("stall:when=3", "'when=3'"),
                                       ("motor-silent", "needs a bus backend")])
def test_a_bad_fault_spec_is_a_user_error_naming_it(spec, word):
    with pytest.raises(UserError, match=word.replace("(", r"\(")):
        run(RunOptions(robot="pegasus", backend="pybullet", faults=[spec], progress=False))


def test_cli_exits_3_and_the_summary_names_the_fault(tmp_path, capsys):
    from footfall.cli import main
    report = tmp_path / "r.json"
    rc = main(["run", "--robot", "pegasus", "--backend", "pybullet", "--duration", "1.5", "--quiet",
               "--fault", "nan-command:joint=RF_HFE:at=0.3", "--report", str(report)])
    out = capsys.readouterr().out
    assert rc == 3
    assert "non-finite command" in out and "RF_HFE" in out
    r = json.loads(report.read_text())
    assert r["safety"]["latched"] and r["safety"]["fault_to_damping_ms"] <= 10.0
