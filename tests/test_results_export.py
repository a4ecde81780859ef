"""Trajectories exported for a user's own tools: ``to_csv`` and ``to_parquet`` of the results.

Read back with the standard library's ``csv``, numpy and pyarrow (not with robotmpc), the
files hold the record's own arrays, one row per grid point, under the model's names with
their units; the per-sample records of a closed loop sit on the sampling rows. Bad paths are
refused with a ``ConfigError``, failed writes are ``OutputError`` and leave no file.
"""

from __future__ import annotations

import csv
import errno
import json
import math
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from robotmpc.errors import ConfigError, OutputError


def headers(names, *, suffix: str = "") -> tuple[list[str], list[str]]:
    """The expected state and input headers: ``name [unit]``."""
    states = [f"{n}{suffix} [{u}]" for n, u in zip(names.x_names, names.x_units, strict=True)]
    inputs = [f"{n}{suffix} [{u}]" for n, u in zip(names.u_names, names.u_units, strict=True)]
    return states, inputs


def read_csv(path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def numeric(rows: list[list[str]], j: int) -> np.ndarray:
    return np.array([float(row[j]) for row in rows])


# -- OcpResult -----------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["benchmark_ocp", "cart_ocp"])
def test_ocp_csv_round_trips_to_the_arrays(which, tmp_path, request):
    r = request.getfixturevalue(which)
    path = r.to_csv(tmp_path / "trajectory.csv")
    assert path == tmp_path / "trajectory.csv"
    states, inputs = headers(r.names)
    header, _ = read_csv(path)
    assert header == ["t [s]", *states, *inputs]
    data = np.genfromtxt(path, delimiter=",", skip_header=1)
    assert data.shape == (r.x.shape[0], 1 + r.x.shape[1] + r.u.shape[1])
    np.testing.assert_array_equal(data[:, 0], r.t)  # full precision: exactly the arrays
    np.testing.assert_array_equal(data[:, 1 : 1 + r.x.shape[1]], r.x)
    np.testing.assert_array_equal(data[:-1, 1 + r.x.shape[1] :], r.u)
    assert np.all(np.isnan(data[-1, 1 + r.x.shape[1] :]))  # no input acts at the last node
    assert os.listdir(tmp_path) == ["trajectory.csv"]  # no temporary file left


def test_ocp_parquet_holds_the_same_columns_with_units_and_scalars(cart_ocp, tmp_path):
    r = cart_ocp
    table = pq.read_table(r.to_parquet(tmp_path / "trajectory.parquet"))
    header, _ = read_csv(r.to_csv(tmp_path / "trajectory.csv"))
    assert table.column_names == header == ["t [s]", "p [m]", "v [m/s]", "F [N]"]
    units = {field.name: field.metadata[b"unit"].decode() for field in table.schema}
    assert units == {"t [s]": "s", "p [m]": "m", "v [m/s]": "m/s", "F [N]": "N"}
    assert table.schema.field("p [m]").metadata[b"name"] == b"p"
    np.testing.assert_array_equal(table.column("t [s]").to_numpy(), r.t)
    np.testing.assert_array_equal(table.column("v [m/s]").to_numpy(), r.x[:, 1])
    force = table.column("F [N]").to_numpy()
    np.testing.assert_array_equal(force[:-1], r.u[:, 0])
    assert math.isnan(force[-1])
    scalars = json.loads(table.schema.metadata[b"robotmpc"])
    assert scalars["record"] == "OcpResult" and scalars["status"] == r.status.value
    assert scalars["cost"] == r.cost and scalars["terminal_error"] == r.terminal_error.tolist()


def test_a_second_export_replaces_the_first(cart_ocp, tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("something else\n" * 1000)
    cart_ocp.to_csv(path)
    _, rows = read_csv(path)
    assert len(rows) == cart_ocp.x.shape[0] and os.listdir(tmp_path) == ["t.csv"]


# -- closed loops ------------------------------------------------------------------------------


def test_closed_loop_csv_has_states_inputs_and_the_step_records_on_the_sampling_rows(closed_loop, tmp_path):
    r = closed_loop
    header, rows = read_csv(r.to_csv(tmp_path / "run.csv"))
    names = r.variables
    states, inputs = headers(names)
    _, plant_inputs = headers(names, suffix="_plant")
    measured, _ = headers(names, suffix="_measured")
    estimates, _ = headers(names, suffix="_estimate")
    assert header[: 1 + len(states) + 2 * len(inputs)] == ["t [s]", *states, *inputs, *plant_inputs]
    for name in ("sample", *measured, *estimates, "status", "solver_status", "iterations", "solve_time [s]"):
        assert name in header
    assert len(rows) == r.x.shape[0]
    col = {name: j for j, name in enumerate(header)}
    np.testing.assert_array_equal(numeric(rows, col["t [s]"]), r.t)
    for i, name in enumerate(states):
        np.testing.assert_array_equal(numeric(rows, col[name]), r.x[:, i])
    for j, (name, plant_name) in enumerate(zip(inputs, plant_inputs, strict=True)):
        np.testing.assert_array_equal(numeric(rows, col[name])[:-1], r.u[:, j])
        np.testing.assert_array_equal(numeric(rows, col[plant_name])[:-1], r.u_plant[:, j])
    # sample k sits on the row of t_k = k delta: every delta / h = 2 rows
    m = r.settings.intervals_per_step
    sample_rows = [k * m for k in range(len(r.steps))]
    assert [i for i, row in enumerate(rows) if row[col["sample"]] != ""] == sample_rows
    for k, row_index in enumerate(sample_rows):
        row, step = rows[row_index], r.steps[k]
        assert int(row[col["sample"]]) == k and row[col["status"]] == step.status.value
        assert (
            row[col["solver_status"]] == step.solver_status and int(row[col["iterations"]]) == step.iterations
        )
        assert float(row[col["solve_time [s]"]]) == step.solve_time_s
        assert [float(row[col[name]]) for name in estimates] == r.x_hat[k].tolist()
        assert [float(row[col[name]]) for name in measured] == r.y[k].tolist()
    other = [row for i, row in enumerate(rows) if i not in sample_rows]
    assert all(row[col["status"]] == "" and math.isnan(float(row[col[estimates[0]]])) for row in other)


def test_closed_loop_parquet_has_typed_columns_and_nulls_between_samples(closed_loop, tmp_path):
    r = closed_loop
    table = pq.read_table(r.to_parquet(tmp_path / "run.parquet"))
    header, _ = read_csv(r.to_csv(tmp_path / "run.csv"))
    assert table.column_names == header
    assert table.schema.field("status").type == pa.string()
    assert table.schema.field("used_fallback").type == pa.bool_()
    assert table.schema.field("iterations").type == pa.int64()
    status = table.column("status").to_pylist()
    m = r.settings.intervals_per_step
    assert [status[k * m] for k in range(len(r.steps))] == [step.status.value for step in r.steps]
    assert status.count(None) == table.num_rows - len(r.steps)
    q1 = f"{r.variables.x_names[0]} [{r.variables.x_units[0]}]"
    np.testing.assert_array_equal(table.column(q1).to_numpy(), r.x[:, 0])
    scalars = json.loads(table.schema.metadata[b"robotmpc"])
    assert scalars["model"] == "benchmark" and scalars["steps"] == len(r.steps)
    assert scalars["settings"]["delta"] == r.settings.delta and scalars["energy"] == r.energy


def test_receding_horizon_csv_has_values_on_the_sampling_rows(receding, tmp_path):
    r = receding
    header, rows = read_csv(r.to_csv(tmp_path / "rh.csv"))
    assert header[:4] == ["t [s]", "p [m]", "v [m/s]", "F [N]"]
    col = {name: j for j, name in enumerate(header)}
    np.testing.assert_array_equal(numeric(rows, col["p [m]"]), r.x[:, 0])
    m = r.settings.intervals_per_step
    values = numeric(rows, col["value"])
    np.testing.assert_array_equal(values[[k * m for k in range(len(r.steps))]], r.values)
    margins = numeric(rows, col["decrease_margin"])
    np.testing.assert_array_equal(margins[[k * m for k in range(len(r.steps) - 1)]], r.decrease_margins)
    table = pq.read_table(r.to_parquet(tmp_path / "rh.parquet"))
    assert table.column_names == header


# -- bad paths ---------------------------------------------------------------------------------


def test_bad_paths_are_refused_before_writing(cart_ocp, tmp_path):
    (tmp_path / "folder.csv").mkdir()
    (tmp_path / "file").write_text("")
    cases = [
        (lambda: cart_ocp.to_csv(tmp_path / "folder.csv"), "is a folder"),
        (lambda: cart_ocp.to_csv(tmp_path / "t.parquet"), r"must end in \.csv"),
        (lambda: cart_ocp.to_parquet(tmp_path / "t.csv"), r"must end in \.parquet or \.pq"),
        (lambda: cart_ocp.to_csv(tmp_path / "file" / "t.csv"), "which is a file"),
        (lambda: cart_ocp.to_csv(str(tmp_path / "a\0b.csv")), "not a valid file name"),
        (lambda: cart_ocp.to_csv(3), r"must be a file name"),
    ]
    for call, message in cases:
        with pytest.raises(ConfigError, match=message):
            call()
    assert sorted(os.listdir(tmp_path)) == ["file", "folder.csv"]


def test_parent_folders_are_made(cart_ocp, tmp_path):
    path = cart_ocp.to_parquet(tmp_path / "new" / "deeper" / "t.pq")
    assert pq.read_table(path).num_rows == cart_ocp.x.shape[0]


@pytest.mark.parametrize("method", ["to_csv", "to_parquet"])
def test_a_failed_write_is_an_output_error_and_leaves_nothing(cart_ocp, tmp_path, monkeypatch, method):
    def full_disk(source, target):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("robotmpc._files.os.replace", full_disk)
    suffix = ".csv" if method == "to_csv" else ".parquet"
    with pytest.raises(OutputError, match="No space left on device"):
        getattr(cart_ocp, method)(tmp_path / f"t{suffix}")
    assert os.listdir(tmp_path) == []
