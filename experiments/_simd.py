"""Vectors of 16 float32 or 8 float64 lanes for numba kernels, each lane IEEE arithmetic as in scalar code.

numba's loop vectorizer leaves the lookup and convolution kernels of :mod:`experiments.certify` scalar:
their accumulators are arrays it cannot prove apart from the weights (and numba leaves LLVM's SLP
vectorizer off). These intrinsics hand LLVM the vectors explicitly: a value of type :data:`F32x16` or
:data:`F64x8` is an LLVM vector, kept in registers across loop iterations. Every operation is
lane by lane and rounds as the scalar operation does (``add`` and ``mul`` round separately, never
fused; ``fma`` rounds once, for the sums whose bounds allow it; ``vmax`` and ``relu`` are
comparisons and selects; ``widen_lo`` and ``widen_hi`` are exact, ``narrow`` rounds to nearest as a
scalar cast to float32 does), so a kernel written with them
gives the bits of its scalar version on any x86-64 CPU: LLVM splits a vector wider than the CPU's
registers into several (two AVX2 registers, four SSE ones).

``load`` and ``store`` take a 1-D C-contiguous array and the index of a vector's first lane; they do
not check bounds (numba does not either, by default): the caller keeps ``i + lanes <= len(a)``.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, models, register_model

__all__ = [
    "F32x16",
    "F64x8",
    "add",
    "fma",
    "load",
    "mul",
    "narrow",
    "relu",
    "splat",
    "store",
    "vabs",
    "vmax",
    "widen_hi",
    "widen_lo",
    "zero_below",
]

_LLVM = {types.float32: ir.FloatType(), types.float64: ir.DoubleType()}
_LANES = {types.float32: 16, types.float64: 8}


class _VectorType(types.Type):
    def __init__(self, dtype: types.Float) -> None:
        self.dtype, self.lanes = dtype, _LANES[dtype]
        super().__init__(name=f"{dtype}x{self.lanes}")


#: 16 float32 lanes (one AVX-512 register).
F32x16 = _VectorType(types.float32)
#: 8 float64 lanes (one AVX-512 register).
F64x8 = _VectorType(types.float64)
_OF = {types.float32: F32x16, types.float64: F64x8}


def _llvm(vt: _VectorType) -> ir.VectorType:
    return ir.VectorType(_LLVM[vt.dtype], vt.lanes)


@register_model(_VectorType)
class _VectorModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):  # type: ignore[no-untyped-def]
        super().__init__(dmm, fe_type, _llvm(fe_type))


def _array(a: types.Type) -> _VectorType | None:
    ok = isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C" and a.dtype in _OF
    return _OF[a.dtype] if ok else None


def _pointer(context, builder, aryty, ary, index, vt):  # type: ignore[no-untyped-def]
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.bitcast(builder.gep(data, [index]), _llvm(vt).as_pointer())


@intrinsic
def load(typingctx, a, i):  # type: ignore[no-untyped-def]
    """The vector ``a[i : i + lanes]``."""
    vt = _array(a)
    if vt is None or not isinstance(i, types.Integer):
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        index = context.cast(builder, args[1], sig.args[1], types.intp)
        align = context.get_abi_sizeof(_LLVM[vt.dtype])
        return builder.load(_pointer(context, builder, sig.args[0], args[0], index, vt), align=align)

    return vt(a, i), codegen


@intrinsic
def store(typingctx, a, i, v):  # type: ignore[no-untyped-def]
    """``a[i : i + lanes] = v``."""
    vt = _array(a)
    if vt is None or v != vt or not isinstance(i, types.Integer):
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        index = context.cast(builder, args[1], sig.args[1], types.intp)
        align = context.get_abi_sizeof(_LLVM[vt.dtype])
        builder.store(args[2], _pointer(context, builder, sig.args[0], args[0], index, vt), align=align)
        return context.get_dummy_value()

    return types.none(a, i, v), codegen


def _broadcast(builder, vt, x):  # type: ignore[no-untyped-def]
    i32 = ir.IntType(32)
    one = builder.insert_element(ir.Constant(_llvm(vt), ir.Undefined), x, ir.Constant(i32, 0))
    return builder.shuffle_vector(
        one, ir.Constant(_llvm(vt), ir.Undefined), ir.Constant(ir.VectorType(i32, vt.lanes), [0] * vt.lanes)
    )


@intrinsic
def splat(typingctx, x):  # type: ignore[no-untyped-def]
    """``x`` (float32 or float64) in every lane."""
    if x not in _OF:
        return None
    vt = _OF[x]
    return vt(x), lambda context, builder, sig, args: _broadcast(builder, vt, args[0])


def _binary(name: str, make):  # type: ignore[no-untyped-def]
    def typer(typingctx, a, b):  # type: ignore[no-untyped-def]
        if not isinstance(a, _VectorType) or a != b:
            return None
        return a(a, b), lambda context, builder, sig, args: make(builder, *args)

    typer.__name__ = name
    return intrinsic(typer)


add = _binary("add", lambda builder, a, b: builder.fadd(a, b))
add.__doc__ = "``a + b`` lane by lane."
mul = _binary("mul", lambda builder, a, b: builder.fmul(a, b))
mul.__doc__ = "``a * b`` lane by lane (rounded on its own: never fused with an addition)."
vmax = _binary("vmax", lambda builder, a, b: builder.select(builder.fcmp_ordered(">", a, b), a, b))
vmax.__doc__ = "``a if a > b else b`` lane by lane (numba's ``max`` of two floats)."


@intrinsic
def relu(typingctx, v):  # type: ignore[no-untyped-def]
    """``v if v > 0 else 0`` lane by lane (+0 where ``v`` is not positive)."""
    if not isinstance(v, _VectorType):
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        zero = ir.Constant(_llvm(v), None)
        return builder.select(builder.fcmp_ordered(">", args[0], zero), args[0], zero)

    return v(v), codegen


@intrinsic
def zero_below(typingctx, v, e):  # type: ignore[no-untyped-def]
    """``0 if v < -e else e`` lane by lane: a bound ``e`` that vanishes where ``v`` is certainly negative."""
    if not isinstance(v, _VectorType) or v != e:
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        zero = ir.Constant(_llvm(v), None)
        below = builder.fcmp_ordered("<", args[0], builder.fneg(args[1]))
        return builder.select(below, zero, args[1])

    return v(v, e), codegen


@intrinsic
def vabs(typingctx, v):  # type: ignore[no-untyped-def]
    """``|v|`` lane by lane."""
    if not isinstance(v, _VectorType):
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        vty = _llvm(v)
        name = f"llvm.fabs.v{v.lanes}f{32 if v.dtype == types.float32 else 64}"
        fabs = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vty, [vty]), name)
        return builder.call(fabs, [args[0]])

    return v(v), codegen


@intrinsic
def fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """``a * b + c`` lane by lane, rounded once (a fused multiply-add; for sums whose bound allows it)."""
    if not isinstance(a, _VectorType) or not a == b == c:
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        vty = _llvm(a)
        name = f"llvm.fma.v{a.lanes}f{32 if a.dtype == types.float32 else 64}"
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vty, [vty, vty, vty]), name)
        return builder.call(fn, args)

    return a(a, b, c), codegen


def _widen(half: int):  # type: ignore[no-untyped-def]
    def typer(typingctx, v):  # type: ignore[no-untyped-def]
        if v != F32x16:
            return None

        def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
            i32 = ir.IntType(32)
            lanes = ir.Constant(ir.VectorType(i32, 8), list(range(8 * half, 8 * half + 8)))
            part = builder.shuffle_vector(args[0], ir.Constant(_llvm(F32x16), ir.Undefined), lanes)
            return builder.fpext(part, _llvm(F64x8))

        return F64x8(v), codegen

    typer.__name__ = f"widen_{'lo' if half == 0 else 'hi'}"
    return intrinsic(typer)


widen_lo = _widen(0)
widen_lo.__doc__ = "Lanes 0-7 of a float32 vector as float64 (exact)."
widen_hi = _widen(1)
widen_hi.__doc__ = "Lanes 8-15 of a float32 vector as float64 (exact)."


@intrinsic
def narrow(typingctx, lo, hi):  # type: ignore[no-untyped-def]
    """Two float64 vectors as one float32 vector (``lo`` in lanes 0-7), each lane rounded to nearest, as
    ``np.float32(x)`` rounds."""
    if lo != F64x8 or hi != F64x8:
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        half = ir.VectorType(ir.FloatType(), 8)
        a, b = builder.fptrunc(args[0], half), builder.fptrunc(args[1], half)
        return builder.shuffle_vector(a, b, ir.Constant(ir.VectorType(ir.IntType(32), 16), list(range(16))))

    return F32x16(lo, hi), codegen
