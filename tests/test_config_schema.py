"""The controller's and the driver's files against every loader: a misspelled
key, an unknown table, a string where a number belongs and a NaN each make
amsmc-controller, amsmc-hwio, amsmc-offline and the bindings refuse the file
(exit code 2 for the programs), naming the file, the line and the key. The
reference pages in docs/reference/ are the schemas' own output, and the
tuner's spaces lie inside the schema's valid ranges.

Every case runs the real binaries on a file a user could write; nothing is
mocked. The programs refuse before they open LCM or Modbus, so nothing here
waits on a transport.
"""

from __future__ import annotations

import re
import subprocess

import pytest

from pybench.hil.lcm_link import free_udpm_url

# (what the user did, the text replaced, the replacement, the key the message must name)
CONTROLLER_SLIPS = [
    ("misspelled key", "pressure_filter_tau_s =", "pressure_filtr_tau_s =", "estimator.pressure_filtr_tau_s"),
    ("unknown table", "[passivity]", "[pasivity]", "[pasivity]"),
    ("misspelled key of the paper's law", "gamma_k =", "gama_k =", "amsmc_paper.gama_k"),
    ("bad value of the paper's law", "gamma_k = 1.0155829007768168e-06", "gamma_k = -1.0", "amsmc_paper.gamma_k"),
    ("string for a number", "u_max_v = 10.0", 'u_max_v = "ten"', "controller.u_max_v"),
    ("nan", "safe_command_v = 0.0", "safe_command_v = nan", "controller.safe_command_v"),
]
DRIVER_SLIPS = [
    ("misspelled key", "response_timeout_s =", "responce_timeout_s =", "modbus.responce_timeout_s"),
    ("unknown table", "[watchdog]", "[watchdogs]", "[watchdogs]"),
    ("string for a number", "port = 1502", 'port = "1502"', "modbus.port"),
    ("nan", "reconnect_interval_s = 0.2", "reconnect_interval_s = nan", "modbus.reconnect_interval_s"),
]


def _slipped(source, tmp_path, old: str, new: str) -> tuple:
    text = source.read_text()
    at = text.index(old)
    line = text.count("\n", 0, at) + 1
    path = tmp_path / source.name
    path.write_text(text[:at] + new + text[at + len(old):])
    return path, line


def _assert_refused(result, path, line: int, key: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert f"{path}:{line}:" in result.stderr and key in result.stderr, result.stderr
    assert "ready" not in result.stdout


@pytest.mark.parametrize("what, old, new, key", CONTROLLER_SLIPS, ids=[s[0] for s in CONTROLLER_SLIPS])
def test_a_slip_in_the_controller_file_is_refused_by_every_loader(build_dir, repo_dir, tmp_path, what, old, new, key):
    from pybench.campaign.inproc import load_bindings

    path, line = _slipped(repo_dir / "config" / "reference_controller.toml", tmp_path, old, new)
    url = free_udpm_url()
    runs = {
        "amsmc-controller": [build_dir / "cpp" / "amsmc-controller", "--config", path, "--lcm-url", url,
                             "--no-mlock", "--rt-priority", "0"],
        "amsmc-controller --check-config": [build_dir / "cpp" / "amsmc-controller", "--check-config", path],
        "amsmc-offline": [build_dir / "cpp" / "amsmc-offline", "--config", path, "--trajectory",
                          repo_dir / "config" / "trajectories" / "paper_like.toml", "--out", tmp_path / "offline"],
    }
    for name, args in runs.items():
        result = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=60)
        _assert_refused(result, path, line, key)
        assert result.stderr.startswith(f"{name.split()[0]}: "), result.stderr
    bindings = load_bindings()
    with pytest.raises(bindings.ConfigError, match=re.escape(f"{path}:{line}:") + ".*" + re.escape(key)):
        bindings.ControlLoop.from_file(str(path))
    with pytest.raises(bindings.ConfigError, match=re.escape(f"mine.toml:{line}:") + ".*" + re.escape(key)):
        bindings.ControlLoop.from_toml(path.read_text(), "mine.toml")


def test_an_unknown_key_gets_the_nearest_valid_name(build_dir, repo_dir, tmp_path):
    path, line = _slipped(repo_dir / "config" / "reference_controller.toml", tmp_path, "pressure_filter_tau_s =",
                          "pressure_filtr_tau_s =")
    result = subprocess.run([str(build_dir / "cpp" / "amsmc-controller"), "--config", str(path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip() == (f"amsmc-controller: {path}:{line}:1: unknown key estimator.pressure_filtr_tau_s"
                                     " = 0.003 in the controller file; did you mean "
                                     "`estimator.pressure_filter_tau_s`?")


@pytest.mark.parametrize("what, old, new, key", DRIVER_SLIPS, ids=[s[0] for s in DRIVER_SLIPS])
def test_a_slip_in_the_drivers_file_is_refused(build_dir, repo_dir, tmp_path, what, old, new, key):
    path, line = _slipped(repo_dir / "config" / "hwio_virtual_rig.toml", tmp_path, old, new)
    for args in (["--config", str(path), "--lcm-url", free_udpm_url(), "--no-mlock", "--rt-priority", "0"],
                 ["--check-config", str(path)]):
        result = subprocess.run([str(build_dir / "cpp" / "amsmc-hwio")] + args, capture_output=True, text=True,
                                timeout=60)
        _assert_refused(result, path, line, key)


def _canonical(check_output: str) -> str:
    """--check-config's listing without its comments: the effective configuration's text."""
    lines = [line.split("  #")[0].rstrip() for line in check_output.splitlines() if not line.startswith("#")]
    return "\n".join(lines) + "\n"


def _file_lines(path) -> dict[str, int]:
    """Each dotted key of a TOML file and the line it is on (tables by their headers)."""
    lines, table = {}, ""
    for n, text in enumerate(path.read_text().splitlines(), start=1):
        text = text.split("#")[0].strip()
        if text.startswith("["):
            table = text.strip("[]")
        elif "=" in text:
            key, value = (part.strip() for part in text.split("=", 1))
            lines[f"{table}.{key}"] = n
            if value.startswith("{"):  # an inline table: its keys are on the same line
                for pair in value.strip("{}").split(","):
                    lines[f"{table}.{key}.{pair.split('=')[0].strip()}"] = n
    return lines


@pytest.mark.parametrize("program, config", [("amsmc-controller", "reference_controller.toml"),
                                             ("amsmc-hwio", "hwio_virtual_rig.toml")])
def test_check_config_prints_every_effective_key_and_where_it_came_from(build_dir, repo_dir, program, config):
    import hashlib
    import json
    import tomllib

    path = repo_dir / "config" / config
    result = subprocess.run([str(build_dir / "cpp" / program), "--check-config", str(path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"# {program} --check-config {path}: valid\n")
    schema = json.loads(subprocess.run([str(build_dir / "cpp" / program), "--print-schema", "json"],
                                       capture_output=True, text=True, timeout=60, check=True).stdout)
    printed = tomllib.loads(result.stdout)
    in_file = tomllib.loads(path.read_text())
    where = _file_lines(path)

    def lookup(tree, name):
        for part in name.split("."):
            tree = tree[part]
        return tree

    origins, table = {}, ""
    for line in result.stdout.splitlines():
        if line.startswith("["):
            table = line.strip("[]")
        elif "  # " in line and not line.startswith("#"):
            key, comment = line.split("  # ")
            origins[f"{table}.{key.split('=')[0].strip()}"] = comment
    defaults = 0
    for key in schema:
        name = key["name"]
        value = lookup(printed, name)  # every key is printed
        try:
            given = lookup(in_file, name)
        except KeyError:
            given = None
        if given is None:
            assert origins[name].startswith("default"), name
            defaults += 1
        else:
            assert value == given, name  # the file's value, read back exactly
            assert origins[name] == f"file, line {where[name]}", name
    assert defaults > 0, "the check sees a default, so the file/default split is not trivial"
    if program == "amsmc-controller":
        sha = result.stdout.rstrip().rsplit(" ", 1)[1]
        assert sha == hashlib.sha256(_canonical(result.stdout).encode()).hexdigest()
        assert len(printed) == len({k["name"].split(".")[0] for k in schema})


def test_the_effective_configuration_reads_back_to_itself(build_dir, repo_dir, tmp_path):
    """Its text is a controller file: checked again, it gives the same text and hash."""
    binary = str(build_dir / "cpp" / "amsmc-controller")
    first = subprocess.run([binary, "--check-config", str(repo_dir / "config" / "reference_controller.toml")],
                           capture_output=True, text=True, timeout=60, check=True).stdout
    again_file = tmp_path / "effective.toml"
    again_file.write_text(_canonical(first))
    again = subprocess.run([binary, "--check-config", str(again_file)], capture_output=True, text=True, timeout=60,
                           check=True).stdout
    assert _canonical(again) == _canonical(first)
    assert again.rstrip().rsplit(" ", 1)[1] == first.rstrip().rsplit(" ", 1)[1]
    # An option given with --check-config is checked and shown as the command line's.
    changed = subprocess.run([binary, "--check-config", str(again_file), "--period", "0.002"],
                             capture_output=True, text=True, timeout=60, check=True).stdout
    assert re.search(r"^period_s = 0.002 +# command line$", changed, flags=re.MULTILINE), changed
    assert changed.rstrip().rsplit(" ", 1)[1] != first.rstrip().rsplit(" ", 1)[1]
    refused = subprocess.run([binary, "--check-config", str(again_file), "--period", "0"], capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode == 2 and "loop.period_s must be in [1e-05, 1] s, got 0" in refused.stderr


def test_the_driver_refuses_a_controller_file_naming_its_first_table(build_dir, repo_dir):
    """The files mixed up: the controller's [controller] is no table of the driver's file."""
    path = repo_dir / "config" / "reference_controller.toml"
    result = subprocess.run([str(build_dir / "cpp" / "amsmc-hwio"), "--config", str(path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert f"{path}:" in result.stderr and "unknown table [controller] in the driver's file" in result.stderr


@pytest.mark.parametrize("program, page", [("amsmc-controller", "configuration.md"),
                                           ("amsmc-hwio", "hwio_configuration.md")])
def test_the_reference_page_is_the_schemas_output(build_dir, repo_dir, program, page):
    generated = subprocess.run([str(build_dir / "cpp" / program), "--print-schema", "markdown"],
                               capture_output=True, text=True, timeout=60, check=True).stdout
    committed = (repo_dir / "docs" / "reference" / page).read_text()
    assert committed == generated, (f"docs/reference/{page} is not {program}'s schema: regenerate it with "
                                    f"build/cpp/{program} --print-schema markdown > docs/reference/{page}")


def test_the_schema_as_json_lists_every_key_the_reference_page_has(build_dir, repo_dir):
    import json

    keys = json.loads(subprocess.run([str(build_dir / "cpp" / "amsmc-controller"), "--print-schema", "json"],
                                     capture_output=True, text=True, timeout=60, check=True).stdout)
    page = (repo_dir / "docs" / "reference" / "configuration.md").read_text()
    rows = re.findall(r"^\| `([a-z0-9_]+)` \|", page, flags=re.MULTILINE)
    assert [k["name"].rsplit(".", 1)[1] for k in keys] == rows
    assert len(keys) > 110 and sum(k["live"] for k in keys) > 20


def test_the_tuners_spaces_lie_inside_the_schemas_valid_ranges():
    from pybench.campaign import tuning

    tuning.check_spaces()
    assert tuning.SATURATED == ("freeze", "leak", "conditional")
    # The check can fail: a space reaching past a key's valid range is named.
    bad = {law: dict(space) for law, space in tuning.SPACES.items()}
    bad["amsmc"]["observer_rad_s"] = (5.0, 600.0, True)  # the observer's w is at most 500 rad/s
    with pytest.raises(ValueError, match="amsmc: the search range .* of observer_rad_s leaves "
                                         "amsmc.disturbance_observer_rad_s"):
        tuning.check_spaces(bad)
    bad = {law: dict(space) for law, space in tuning.SPACES.items()}
    bad["amsmc"]["saturated_adaptation"] = ("choice", ("freeze", "always"))
    with pytest.raises(ValueError, match="'always'"):
        tuning.check_spaces(bad)


@pytest.mark.parametrize("name", ["reference_controller.toml", "candidates/amsmc_robust.toml"])
def test_a_shipped_controller_files_comments_say_what_each_key_is(build_dir, repo_dir, name):
    """Each key's comment is its schema's unit and description, so that none holds a figure that can go
    stale; how the values were found is docs/reference/index.md's and the CHANGELOG's. The model block is the identification tool's."""
    import json

    schema = {k["name"]: k for k in json.loads(subprocess.run(
        [str(build_dir / "cpp" / "amsmc-controller"), "--print-schema", "json"], capture_output=True, text=True,
        timeout=60, check=True).stdout)}
    table, in_model, checked = "", False, 0
    for line in (repo_dir / "config" / name).read_text().splitlines():
        if line.startswith("# >>> identified model"):
            in_model = True
        elif line.startswith("# <<< identified model"):
            in_model = False
        elif line.startswith("["):
            table = line.strip("[]")
        elif "=" in line and not line.startswith("#") and not in_model:
            key = f"{table}.{line.split('=')[0].strip()}"
            unit, description = schema[key]["unit"], schema[key]["description"]
            assert line.split(" # ", 1)[1] == (f"{unit}: {description}" if unit else description), line
            checked += 1
    assert checked > 50  # the candidate leaves the estimators to their defaults
