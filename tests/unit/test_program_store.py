"""program_store: a program traced once is read back from disk, not traced again, and answers as
the function does; anything that changes its trace is another program."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce import program_store
from diffforce.analysis import stability
from diffforce.simulation.parameters import vary


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(program_store, "folder", lambda: tmp_path)
    monkeypatch.setattr(program_store, "_unexportable", set())
    traces = []
    poles_and_rest = stability._poles_and_rest  # looked up when _margins_of is traced: counts its traces

    def counted(*args, **kwargs):
        traces.append(1)
        return poles_and_rest(*args, **kwargs)
    monkeypatch.setattr(stability, "_poles_and_rest", counted)
    return tmp_path, traces


def _args(name="hybrid_slanted", lanes=3, control="sampled"):
    scn = df.scenario(name).replace(control=control)
    batch = jax.vmap(lambda k: vary(scn, {"k_e": k}, "fixed"))(jnp.geomspace(1e3, 1e5, lanes))
    return batch, np.zeros((lanes, stability.rest_size(batch))), False


def _compiled(args):
    jax.clear_caches()  # JAX keeps the jaxprs of earlier traces (of parts of one, too): each count starts afresh
    return program_store.compiled(stability._margins_of, args)


def _direct(args):
    jax.clear_caches()  # JAX keeps the jaxpr of a trace: the function is traced afresh
    return stability._margins_of(*args)


def _same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert jax.tree.structure(a) == jax.tree.structure(b)


@pytest.mark.slow
def test_a_stored_program_is_read_back_without_tracing_and_answers_as_the_function(store):
    folder, traces = store
    args = _args()
    first = _compiled(args)(*args)
    assert len(traces) == 1 and len(list(folder.glob("*.exported"))) == 1
    again = _compiled(args)(*args)
    assert len(traces) == 1  # read back: not traced
    direct = _direct(args)
    assert len(traces) == 2  # the function itself, traced as usual
    _same(again, direct)
    _same(first, direct)
    assert again[0].control == "sampled"  # the results' static fields come back too


@pytest.mark.slow
@pytest.mark.parametrize("other", [dict(lanes=4), dict(control="continuous"), dict(name="stiffness_slanted")])
def test_what_changes_a_trace_is_another_program(store, other):
    folder, traces = store
    args = _args()
    _compiled(args)
    changed = _args(**other)
    out = _compiled(changed)(*changed)
    assert len(traces) == 2 and len(list(folder.glob("*.exported"))) == 2
    _same(out, _direct(changed))


@pytest.mark.slow
def test_an_entry_cut_short_is_a_miss_and_is_written_again(store):
    folder, traces = store
    args = _args()
    _compiled(args)
    (entry,) = folder.glob("*.exported")
    entry.write_bytes(entry.read_bytes()[:100])
    out = _compiled(args)(*args)
    assert len(traces) == 2
    _same(out, _direct(args))
    _compiled(args)
    assert len(traces) == 3  # the entry written again is whole: read back, not traced (the third was _direct)


def test_functions_whose_trace_the_key_cannot_see_are_not_stored(store):
    folder, _ = store
    scale = 3.0
    closing = jax.jit(lambda x: scale * x)  # a lambda: another of the same name could be anything
    assert not program_store.storable(closing)
    assert float(program_store.compiled(closing, (jnp.asarray(2.0),))(jnp.asarray(2.0))) == 6.0
    assert program_store.storable(stability._margins_of)
    assert list(folder.glob("*")) == []


def test_a_static_argument_is_its_repr():
    a, b = program_store.Static({"terms": [1.0, "ise"]}), program_store.Static({"terms": [1.0, "ise"]})
    assert a == b and hash(a) == hash(b) and a.value == {"terms": [1.0, "ise"]}
    assert a != program_store.Static({"terms": [1.5, "ise"]})


class _Outside(NamedTuple):  # a pytree node of code outside diffforce (this test module)
    x: object


def test_arguments_that_name_code_outside_diffforce_are_not_stored(store):
    """The key covers diffforce's source only: a structure with a class of the user's own (a control
    law's gains, say) is compiled as usual, so an edit to that class is never served stale."""
    folder, _ = store
    args = _args()
    assert program_store.key(stability._margins_of, (args, _Outside(1.0)), {}) is None
    assert program_store.key(stability._margins_of, args, {}) is not None
    assert program_store.key(stability._margins_of, args, {"task": program_store.Static(_Outside(1.0))}) is None
    assert list(folder.glob("*")) == []


@pytest.mark.slow
def test_the_store_keeps_the_most_recently_used_entries_within_its_size(store, monkeypatch):
    folder, _ = store
    programs = [_args(lanes=n) for n in (2, 3, 4)]
    for args in programs:
        _compiled(args)
    entries = sorted(folder.glob("*.exported"), key=lambda p: p.stat().st_mtime)
    assert len(entries) == 3
    import os
    for age, entry in enumerate(entries):  # oldest first, a second apart
        os.utime(entry, (1e9 + age, 1e9 + age))
    _compiled(programs[0])  # read back: now the most recently used
    monkeypatch.setattr(program_store, "KEPT_BYTES", entries[0].stat().st_size + entries[2].stat().st_size)
    program_store._bounded(folder)
    assert sorted(folder.glob("*.exported")) == sorted([entries[0], entries[2]])  # the least recently used went
