"""The message contract across languages: C++ encodes and Python decodes each
type, and the other way round, compared field by field and bit for bit.

The C++ side is build/cpp/tests/amsmc-lcmtypes-roundtrip; it prints the fields
it encoded or decoded as JSON (17 significant digits, so exact).
"""

from __future__ import annotations

import json
import math
import random
import struct
import subprocess

import pytest

TYPES = ["sensor_t", "command_t", "trajectory_t", "request_t", "status_t", "hwio_status_t", "config_t", "config_set_t",
         "config_answer_t"]
INT_RANGES = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}


def _lcm_class(name: str):
    import importlib

    return getattr(importlib.import_module(f"amsmc.{name}"), name)


def _same(a, b) -> bool:
    """Bit-exact equality for doubles (NaN equals NaN, -0.0 differs from 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return struct.pack("<d", float(a)) == struct.pack("<d", float(b)) or (math.isnan(a) and math.isnan(b))
    return a == b


def _assert_fields_equal(msg, fields: dict, type_name: str) -> None:
    assert set(fields) == set(msg.__slots__), f"{type_name}: the C++ tool and the Python type list different fields"
    for name in msg.__slots__:
        ours, theirs = getattr(msg, name), fields[name]
        if hasattr(ours, "__slots__"):  # a nested type (the auth_t signature every type ends with)
            _assert_fields_equal(ours, theirs, f"{type_name}.{name}")
        elif isinstance(ours, (list, tuple)):
            assert len(ours) == len(theirs), f"{type_name}.{name}: length"
            bad = [i for i, (a, b) in enumerate(zip(ours, theirs)) if not _same(a, b)]
            assert not bad, f"{type_name}.{name}[{bad[0]}]: python {ours[bad[0]]!r} != c++ {theirs[bad[0]]!r}"
        else:
            assert _same(ours, theirs), f"{type_name}.{name}: python {ours!r} != c++ {theirs!r}"


def _random_value(rng: random.Random, typename: str):
    if typename in INT_RANGES:
        bits = INT_RANGES[typename]
        return rng.randint(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    if typename == "double":
        return rng.choice([math.nan, -0.0, 5e-324, rng.uniform(-1e6, 1e6), rng.uniform(-1, 1)])
    if typename == "string":
        return "".join(rng.choice(["α", "fault", " ", '"', "\\", "\n", "7"]) for _ in range(8))
    if typename.startswith("amsmc."):
        return _random_message(_lcm_class(typename.split(".", 1)[1]), rng)
    raise AssertionError(f"no generator for {typename}")


def _random_message(cls, rng: random.Random):
    msg = cls()
    for name, typename, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
        if dims and dims[0] is not None:
            setattr(msg, name, [_random_value(rng, typename) for _ in range(int(dims[0]))])
        else:
            setattr(msg, name, _random_value(rng, typename))
    return msg


@pytest.fixture(scope="module")
def tool(build_dir):
    path = build_dir / "cpp" / "tests" / "amsmc-lcmtypes-roundtrip"
    assert path.exists(), f"{path} is missing: run `make build`"
    return path


@pytest.mark.parametrize("type_name", TYPES)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cpp_encodes_python_decodes(tool, tmp_path, type_name, seed):
    blob = tmp_path / f"{type_name}.bin"
    out = subprocess.run([tool, "encode", type_name, str(seed), blob], check=True, capture_output=True, text=True)
    fields = json.loads(out.stdout)
    msg = _lcm_class(type_name).decode(blob.read_bytes())
    _assert_fields_equal(msg, fields, type_name)


@pytest.mark.parametrize("type_name", TYPES)
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_python_encodes_cpp_decodes(tool, tmp_path, type_name, seed):
    msg = _random_message(_lcm_class(type_name), random.Random(seed))
    blob = tmp_path / f"{type_name}.bin"
    blob.write_bytes(msg.encode())
    out = subprocess.run([tool, "decode", type_name, blob], check=True, capture_output=True, text=True)
    _assert_fields_equal(msg, json.loads(out.stdout), type_name)


def test_a_changed_field_is_detected(tool, tmp_path):
    """The comparison can fail: flip one double of an encoded sensor_t."""
    blob = tmp_path / "sensor_t.bin"
    fields = json.loads(
        subprocess.run([tool, "encode", "sensor_t", "5", blob], check=True, capture_output=True, text=True).stdout
    )
    msg = _lcm_class("sensor_t").decode(blob.read_bytes())
    msg.position_m = float(msg.position_m) + 1.0 if not math.isnan(msg.position_m) else 0.0
    with pytest.raises(AssertionError, match="position_m"):
        _assert_fields_equal(msg, fields, "sensor_t")


def test_every_field_comments_its_unit(repo_dir):
    """Each field of each .lcm file has a comment line right above it."""
    for path in sorted((repo_dir / "lcmtypes").glob("*.lcm")):
        lines = path.read_text().splitlines()
        for i, line in enumerate(lines):
            stripped = line.strip()
            if stripped.endswith(";") and not stripped.startswith(("package", "//")):
                assert lines[i - 1].strip().startswith("//"), f"{path.name}:{i + 1}: {stripped} has no comment"
