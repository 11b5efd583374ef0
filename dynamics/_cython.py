"""What the typed cycle's modules need of Cython's pure-Python mode when Cython is not installed.

The typed modules (`canarm.compiled.TYPED_MODULES`) are plain Python with Cython's types in
their annotations and decorators (``cython.cclass``, ``cython.cfunc``, ``cython.double``...).
Compiled, ``import cython`` is Cython's own compile-time module.  Interpreted, it is Cython's
``Shadow`` module where Cython is installed, and this one where it is not (a ``pip install .``
runs without Cython once built): the decorators return what they decorate, the types are
names only, ``compiled`` is false.  SQLAlchemy's ``util/cython.py`` does the same.

It lives in `dynamics`, the lowest room the typed modules share (controller, firmware_sim and
canarm may import it; protocol's modules are not typed).
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

F = TypeVar("F")

compiled = False


def _identity(f: F) -> F:
    return f


def _decorator(*args: Any, **kwargs: Any) -> Callable[[F], F]:
    return _identity


cclass = cfunc = ccall = inline = final = _identity
locals = exceptval = boundscheck = wraparound = cdivision = nogil = _decorator  # noqa: A001


def declare(t: Any = None, value: Any = None, **kwargs: Any) -> Any:
    return value


def cast(t: Any, value: Any, typecheck: bool = False) -> Any:
    return value


class _Type:
    """A C type's name; subscripted (``double[8]``) it is still only a name."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __getitem__(self, item: Any) -> "_Type":
        return self

    def __call__(self, value: Any = None) -> Any:
        return value

    def __repr__(self) -> str:
        return f"cython.{self.name}"


double = _Type("double")
float = _Type("float")  # noqa: A001
int = _Type("int")  # noqa: A001
long = _Type("long")
longlong = _Type("longlong")
Py_ssize_t = _Type("Py_ssize_t")
bint = _Type("bint")
uchar = _Type("uchar")
uint = _Type("uint")
ulong = _Type("ulong")
