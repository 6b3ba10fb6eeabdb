"""hpc_mca.jit.njit: one compilation per argument type, not per constant value."""
import numpy as np

from hpc_mca.jit import njit


@njit
def _scaled(a, k, flag):
    return a[k] * 2.0 if flag else a[k]


@njit(cache=False)
def _caller(a):
    # constants typed Literal[int](0), Literal[int](1), Literal[bool](True/False) by numba
    return _scaled(a, 0, True) + _scaled(a, 1, False) + _scaled(a, 2, True)


def test_constants_do_not_multiply_compilations():
    a = np.arange(3.0)
    assert _caller(a) == 0.0 * 2.0 + 1.0 + 2.0 * 2.0
    # numba's own njit compiles _scaled three times here (one per constant pair)
    assert len(_scaled.signatures) == 1
    assert "Literal" not in str(_scaled.signatures[0])


def test_decorator_forms():
    @njit
    def bare(x):
        return x + 1

    @njit(cache=False, error_model="numpy")
    def with_options(x):
        return x / 0.0

    assert bare(1) == 2
    assert with_options(1.0) == np.inf      # error_model reached numba: no ZeroDivisionError


@njit(cache=True)
def _cached_square(x):
    return x * x


def test_is_cached_tells_a_cached_signature():
    from hpc_mca.jit import is_cached
    assert _cached_square(3.0) == 9.0              # compiled (or loaded) and saved: float64
    assert is_cached(_cached_square, (2.0,))
    assert not is_cached(_cached_square, (np.zeros(2, np.complex64),))   # never compiled
    assert not is_cached(len, (1,))                # not a dispatcher: False, no error
