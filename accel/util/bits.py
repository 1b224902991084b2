"""Single instructions for numba loops: bit counts of 64-bit words (LLVM's ``cttz`` and ``ctpop``) and a cache
prefetch (``llvm.prefetch``)."""

from llvmlite import ir
from numba import types
from numba.extending import intrinsic


def _unary(name, doc):
    @intrinsic
    def count(typingctx, word):
        if word != types.uint64:
            return None

        def codegen(context, builder, sig, args):
            i64 = ir.IntType(64)
            if name == "llvm.cttz":
                # The second operand: a zero word's result is defined (64), not poison.
                fn = builder.module.declare_intrinsic(name, [i64], ir.FunctionType(i64, [i64, ir.IntType(1)]))
                return builder.call(fn, [args[0], ir.IntType(1)(0)])
            fn = builder.module.declare_intrinsic(name, [i64], ir.FunctionType(i64, [i64]))
            return builder.call(fn, [args[0]])

        return types.int64(word), codegen

    count.__doc__ = doc
    return count


trailing_zeros = _unary("llvm.cttz", "The zero bits of ``word`` (uint64) below its lowest set bit, an int64; 64 for 0.")
popcount = _unary("llvm.ctpop", "The set bits of ``word`` (uint64), an int64.")


@intrinsic
def prefetch(typingctx, array, index):
    """Ask the CPU to bring ``array[index]`` (a 1-d array, int64 index, unchecked) into its caches; a hint, which
    never faults."""
    if not isinstance(array, types.Array) or array.ndim != 1 or not isinstance(index, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        data = context.make_array(sig.args[0])(context, builder, args[0]).data
        address = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fn = builder.module.declare_intrinsic("llvm.prefetch", [address.type],
                                              ir.FunctionType(ir.VoidType(), [address.type, i32, i32, i32]))
        # Read, kept in every level (locality 3), data cache.
        builder.call(fn, [address, i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.none(array, index), codegen
