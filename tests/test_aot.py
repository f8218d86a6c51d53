"""The kernels' executable store (`jaxcuts._aot`, docs/design.md §6 "Caches"): a variant compiled
once is loaded back bit for bit, transformations and unportable static arguments bypass it, a
damaged file or one that does not run is compiled again, and threads compile a variant once."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcuts import _aot


def _scaled(x, y, *, power):
    return jnp.sin(x) ** power + y, jnp.sum(x * y)


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(_aot, "_store_dir", tmp_path)
    monkeypatch.setattr(_aot, "_store_checked", True)
    return tmp_path


def _args():
    rng = np.random.default_rng(0)
    return rng.random((64, 3), dtype=np.float32), rng.random((64, 3), dtype=np.float32)


def test_a_stored_variant_loads_back_bit_for_bit(store):
    x, y = _args()
    before = dict(_aot.COUNTS)
    first = _aot.Kernel(_scaled, static_argnames=("power",))
    a = first(x, y, power=3)
    assert _aot.COUNTS["stored"] == before["stored"] + 1 and len(list(store.iterdir())) == 1
    second = _aot.Kernel(_scaled, static_argnames=("power",))  # a new process's view of the store
    b = second(x, y, power=3)
    assert _aot.COUNTS["loaded"] == before["loaded"] + 1
    reference = jax.jit(_scaled, static_argnames=("power",))(x, y, power=3)
    for u, v, w in zip(a, b, reference):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(w))
        np.testing.assert_array_equal(np.asarray(v), np.asarray(w))
    # another static value or shape is another variant
    second(x, y, power=2)
    second(x[:10], y[:10], power=3)
    assert len(list(store.iterdir())) == 3 and len(second._compiled) == 3


def test_transformations_and_closures_bypass_the_store(store):
    x, y = _args()
    k = _aot.Kernel(_scaled, static_argnames=("power",))
    g = jax.grad(lambda x: k(x, y, power=2)[1])(x)  # tracers: the plain jit function
    np.testing.assert_allclose(np.asarray(g), y, rtol=1e-6)
    k2 = _aot.Kernel(lambda x, *, f: f(x), static_argnames=("f",))
    np.testing.assert_allclose(np.asarray(k2(x, f=lambda v: 2 * v)), 2 * x)  # a lambda names nothing
    assert list(store.iterdir()) == []


def test_a_damaged_file_is_compiled_again(store):
    x, y = _args()
    _aot.Kernel(_scaled, static_argnames=("power",))(x, y, power=3)
    (path,) = store.iterdir()
    path.write_bytes(b"not an executable")
    before = dict(_aot.COUNTS)
    out = _aot.Kernel(_scaled, static_argnames=("power",))(x, y, power=3)
    assert _aot.COUNTS["compiled"] == before["compiled"] + 1 and _aot.COUNTS["loaded"] == before["loaded"]
    reference = jax.jit(_scaled, static_argnames=("power",))(x, y, power=3)
    for u, w in zip(out, reference):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(w))
    assert path.read_bytes() != b"not an executable"


def test_a_file_that_loads_but_does_not_run_is_compiled_again(store):
    x, y = _args()
    _aot.Kernel(_scaled, static_argnames=("power",))(x, y, power=3)
    (wrong,) = store.iterdir()  # an executable for (64, 3) arguments ...
    k = _aot.Kernel(_scaled, static_argnames=("power",))
    k(x[:10], y[:10], power=3)
    right = next(p for p in store.iterdir() if p != wrong)
    right.write_bytes(wrong.read_bytes())  # ... where the (10, 3) one belongs
    before = dict(_aot.COUNTS)
    out = _aot.Kernel(_scaled, static_argnames=("power",))(x[:10], y[:10], power=3)
    assert _aot.COUNTS["rejected"] == before["rejected"] + 1
    assert _aot.COUNTS["compiled"] == before["compiled"] + 1
    reference = jax.jit(_scaled, static_argnames=("power",))(x[:10], y[:10], power=3)
    for u, w in zip(out, reference):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(w))


def test_threads_compile_a_variant_once(store):
    from concurrent.futures import ThreadPoolExecutor

    x, y = _args()
    k = _aot.Kernel(_scaled, static_argnames=("power",))
    before = dict(_aot.COUNTS)
    with ThreadPoolExecutor(4) as pool:
        outs = list(pool.map(lambda _: k(x, y, power=5), range(8)))
    assert _aot.COUNTS["compiled"] == before["compiled"] + 1
    for o in outs:
        np.testing.assert_array_equal(np.asarray(o[0]), np.asarray(outs[0][0]))


def test_donated_arguments_survive_the_first_call_of_a_loaded_variant(store):
    def add_into(buf, x):
        return buf + x

    x = np.arange(8, dtype=np.float32)
    _aot.Kernel(add_into, donate_argnums=(0,))(jnp.zeros(8), x)
    k = _aot.Kernel(add_into, donate_argnums=(0,))
    before = dict(_aot.COUNTS)
    out = k(jnp.ones(8), x)  # loaded, run on a copy of the donated buffer
    assert _aot.COUNTS["loaded"] == before["loaded"] + 1
    np.testing.assert_array_equal(np.asarray(out), x + 1)
    np.testing.assert_array_equal(np.asarray(k(jnp.ones(8), x)), x + 1)
