"""The package's ``njit``: numba's, compiled once per argument *type*, not per constant value.

Numba types a constant argument of a call between compiled functions as a literal
(``Literal[int](3)``, ``Literal[bool](False)``) and compiles the callee once for every
distinct constant it is called with: the zone kernels' field loaders were compiled 16 times,
the zone row kernels twice, and that was a third of a cold start (~190 s on one core).
Nothing here needs a value specialised in the type (the kernels branch on such arguments
at run time, where the branch is predicted), so calls are typed with the plain types:
one compilation per layout and dtype, and the same machine arithmetic.

Use it as numba's: ``@njit`` or ``@njit(cache=True, error_model="numpy")``.
"""
import numba
from numba.core import types


def _plain_call_template(dispatcher):
    """get_call_template of ``dispatcher`` with the argument types made non-literal."""
    generic = type(dispatcher).get_call_template

    def get_call_template(args, kws):
        args = tuple(types.unliteral(a) for a in args)
        kws = {k: types.unliteral(v) for k, v in kws.items()}
        return generic(dispatcher, args, kws)
    return get_call_template


def njit(*args, **options):
    """numba.njit whose dispatcher compiles calls from compiled code for non-literal types."""
    def wrap(func):
        dispatcher = numba.njit(**options)(func)
        dispatcher.get_call_template = _plain_call_template(dispatcher)
        return dispatcher
    if len(args) == 1 and callable(args[0]) and not options:
        return wrap(args[0])
    if args:
        raise TypeError("njit takes keyword options only (or the function itself)")
    return wrap


def is_cached(dispatcher, args):
    """Whether numba's on-disk cache holds ``dispatcher`` compiled for the types of ``args``
    (Python values, as a call would pass them). False where that cannot be told."""
    try:
        sig = tuple(numba.typeof(a) for a in args)
        cache = dispatcher._cache
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:          # numba's cache internals (not a public API) or no cache
        return False
