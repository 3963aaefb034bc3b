"""The Java classes that lcm-spy uses decode what the C++ controller publishes
(its configuration included), with the same field values as the Python decode
of the same log events.

A short lockstep run of the real controller is logged by the real lcm-logger;
tests/java/DecodeLog.java decodes the log with the generated jar (fields by
reflection, so none is skipped) and prints JSON; every field of every event is
compared with the Python decode, bit for bit for doubles.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import struct
import subprocess

import pytest

from pybench.hil.lcm_link import import_lcmtypes
from pybench.hil.runner import run_scenario
from pybench.scenario import load_scenario


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or struct.pack("<d", float(a)) == struct.pack("<d", float(b))
    return a == b


def _assert_same_fields(msg, fields: dict, where: str) -> None:
    for name in msg.__slots__:
        ours, theirs = getattr(msg, name), fields[name]
        if hasattr(ours, "__slots__"):  # a nested type: the auth_t signature
            assert set(theirs) == set(ours.__slots__), f"{where}.{name}: field lists differ"
            _assert_same_fields(ours, theirs, f"{where}.{name}")
        elif isinstance(ours, (list, tuple)):
            assert all(_same(a, b) for a, b in zip(ours, theirs)) and len(ours) == len(theirs), f"{where}.{name}"
        else:
            assert _same(ours, theirs), f"{where}.{name}: python {ours!r} java {theirs!r}"


@pytest.fixture(scope="module")
def java_decoder(build_dir, tmp_path_factory):
    javac = shutil.which("javac")
    assert javac, "javac is needed to build the lcm-spy types jar (make installs a JDK)"
    import lcm

    lcm_jar = next(p for p in [__import__("pathlib").Path(lcm.__file__).parent.parent / "share" / "java" / "lcm.jar"]
                   if p.exists())
    types_jar = build_dir / "lcmtypes" / "java" / "amsmc_lcmtypes.jar"
    assert types_jar.exists(), f"{types_jar} missing: the build makes it"
    out = tmp_path_factory.mktemp("java")
    src = __import__("pathlib").Path(__file__).parent / "java" / "DecodeLog.java"
    classpath = f"{lcm_jar}:{types_jar}"
    subprocess.run([javac, "-cp", classpath, "-d", str(out), str(src)], check=True, timeout=120)
    return ["java", "-cp", f"{classpath}:{out}", "DecodeLog"]


def test_java_classes_decode_the_controllers_messages_with_equal_fields(java_decoder, repo_dir, tmp_path):
    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=1.0)
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    log = result.out_dir / "run.lcmlog"
    java = subprocess.run(java_decoder + [str(log)], check=True, capture_output=True, text=True, timeout=120)
    decoded = [json.loads(line) for line in java.stdout.splitlines()]
    types = import_lcmtypes()
    import lcm

    python = []
    for event in lcm.EventLog(str(log), "r"):
        for kind, cls in (("AMSMC_SENSOR", types.sensor_t), ("AMSMC_COMMAND", types.command_t),
                          ("AMSMC_STATUS", types.status_t), ("AMSMC_TRAJECTORY", types.trajectory_t),
                          ("AMSMC_REQUEST", types.request_t), ("AMSMC_CONFIG", types.config_t)):
            if event.channel.endswith(kind):
                python.append((event.channel, cls.decode(event.data)))
    assert len(decoded) == len(python) > 2000, "every sensor, command and status of the run"
    statuses = 0
    for j, (channel, msg) in zip(decoded, python):
        assert j["channel"] == channel
        assert set(j) - {"channel", "type"} == set(msg.__slots__), f"{j['type']}: field lists differ"
        _assert_same_fields(msg, j, j["type"])
        statuses += j["type"] == "status_t"
    assert statuses > 900
    # The configuration the controller published at start decodes in lcm-spy's classes too, and
    # its hash is the one every status carries (and the hash of its text).
    configs = [j for j in decoded if j["type"] == "config_t"]
    assert len(configs) == 1
    assert configs[0]["sha256"] == hashlib.sha256(configs[0]["text"].encode()).hexdigest()
    assert {j["config_sha256"] for j in decoded if j["type"] == "status_t"} == {configs[0]["sha256"]}
