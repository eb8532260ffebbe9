"""Traced rollout programs kept on disk (jaxcable.runs.programs): a batch through the store
equals simulate_batch bitwise, whether its program was exported by this process or loaded
from the folder, or loaded ahead from a run's hint; the key changes with everything a trace
depends on; a damaged file is exported again, a damaged or stale hint is ignored."""

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable.io.study_file import load_study
from jaxcable.recovery.types import planning_settings
from jaxcable.runs import programs
from jaxcable.runs.programs import ProgramStore, program_key

SMALL = Path(__file__).resolve().parent.parent / "sweeps" / "failure_study_small.toml"


@pytest.fixture(scope="module")
def batch():
    """16 states of the small study, the variant as data (the study's chunk: the program
    tests/test_verdict.py and the studies compile too)."""
    spec = load_study(SMALL).spec
    cases = spec.states.take(np.arange(16)).cases(jnp.float64)
    settings = planning_settings(spec.settings, "iterative", among=spec.planning)
    return spec.robot, cases, settings


def _equal(a, b):
    for name, x, y in zip(a._fields, a, b, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), name


def test_stored_programs_give_simulate_batch_bitwise(batch, tmp_path):
    ref = jc.simulate_batch(*batch)
    first = ProgramStore(tmp_path)
    assert first.expect("study", "a file's digest") is False  # a named run: no hint yet
    out = first.simulate_batch(*batch)
    assert (first.exported, first.loaded) == (1, 0)
    files = list(tmp_path.glob("*.bin"))
    assert len(files) == 1 and files[0].stat().st_size > 0
    _equal(out, ref)
    # A second call in the process reuses the program.
    _equal(first.simulate_batch(*batch), ref)
    assert first.exported == 1
    # The run recorded its first program under its name.
    (hint,) = (tmp_path / "hints").glob("*.json")
    record = json.loads(hint.read_text())
    assert record["key"] == files[0].stem and record["devices"] == [_device_id(batch)]
    # Another process (a new store on the same folder) loads it instead of tracing; a run of
    # the same name loads it ahead, in a background thread, then uses it.
    second = ProgramStore(tmp_path)
    assert second.expect("study", "a file's digest") is True
    _equal(second.simulate_batch(*batch), ref)
    assert (second.exported, second.loaded, second.ahead) == (0, 1, 1)
    _equal(second.simulate_batch(*batch), ref)  # kept: not loaded again
    assert (second.loaded, second.ahead) == (1, 1)
    assert ProgramStore(tmp_path).expect("study", "another file") is False  # no hint
    # A stale hint (a program of another key) is loaded ahead but not used, then rewritten.
    shutil.copy(files[0], tmp_path / "0000.bin")
    hint.write_text(json.dumps({**record, "key": "0000"}))
    stale = ProgramStore(tmp_path)
    assert stale.expect("study", "a file's digest") is True
    _equal(stale.simulate_batch(*batch), ref)
    assert (stale.exported, stale.loaded, stale.ahead) == (0, 1, 0)
    assert json.loads(hint.read_text()) == record
    # A damaged hint, or one naming a missing program or device, loads nothing ahead.
    for text in (
        "{",
        json.dumps({**record, "key": "missing"}),
        json.dumps({**record, "devices": [99]}),
    ):
        hint.write_text(text)
        assert ProgramStore(tmp_path).expect("study", "a file's digest") is False, text
    # A damaged file is exported again (and replaced).
    files[0].write_bytes(b"not a program")
    third = ProgramStore(tmp_path)
    _equal(third.simulate_batch(*batch), ref)
    assert (third.exported, third.loaded) == (1, 0)
    assert files[0].stat().st_size > 100


def _device_id(batch):
    return next(iter(batch[1].r_fail.devices())).id


def test_the_key_changes_with_what_the_trace_depends_on(batch):
    robot, cases, settings = batch
    dev = jax.local_devices()[:1]

    def key(*args, devices=dev):
        leaves, tree = jax.tree_util.tree_flatten(args)
        return program_key(leaves, tree, devices)

    base = key(robot, cases, settings)
    assert key(robot, cases, settings) == base  # deterministic
    other = {
        "a static setting": key(robot, cases, dataclasses.replace(settings, duration=1.0)),
        "the batch's length": key(robot, jax.tree_util.tree_map(lambda x: x[:8], cases), settings),
        "a dtype": key(
            robot,
            dataclasses.replace(cases, r_fail=cases.r_fail.astype(jnp.float32)),
            settings,
        ),
        "a weak type": key(
            robot,
            cases,
            dataclasses.replace(settings, kp_line=jnp.asarray(settings.kp_line, jnp.float64)),
        ),
        "the devices": key(robot, cases, settings, devices=[]),
    }
    for what, k in other.items():
        assert k != base, what
    # A change of a float's value (a leaf) is data: the same program.
    assert key(robot, cases, dataclasses.replace(settings, kp_line=settings.kp_line * 2)) == base


def test_source_changes_change_the_key(monkeypatch, batch):
    robot, cases, settings = batch
    leaves, tree = jax.tree_util.tree_flatten((robot, cases, settings))
    dev = jax.local_devices()[:1]
    base = program_key(leaves, tree, dev)
    monkeypatch.setattr(programs, "_source_digest", lambda: "another tree")
    assert program_key(leaves, tree, dev) != base


def test_the_store_follows_the_compilation_cache(tmp_path):
    # (JAX fixes its cache folder at the first compilation: changing the setting here only
    # changes what the store reads.)
    before = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert programs.store_for_cache() is None
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        store = programs.store_for_cache()
        assert store.folder == tmp_path / programs.FOLDER
        assert programs.store_for_cache() is store
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
