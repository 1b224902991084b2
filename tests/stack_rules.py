"""The reconvergence-stack rule of simt.warps, written out with Python lists and sets for the tests' slow replays."""


def diverge(stack, pc, mask, at, ipdom):
    """Update ``stack`` after its top entry ``[pc, rpc, mask]`` ran block ``pc``.

    ``at(x)`` is the block that member ``x`` of ``mask`` (a lane or a slot) goes to next.  All going to one block:
    the entry moves there.  Otherwise the entry waits at ``r = ipdom[pc]`` (or is popped if it already reconverges
    at ``r``), and each other target gets an entry reconverging at ``r``, pushed in descending block id so that the
    lowest runs first.
    """
    targets = {at(x) for x in mask}
    if len(targets) == 1:
        stack[-1][0] = targets.pop()
        return
    r = int(ipdom[pc])
    if stack[-1][1] == r:
        stack.pop()
    else:
        stack[-1][0] = r
    for t in sorted(targets - {r}, reverse=True):
        stack.append([t, r, {x for x in mask if at(x) == t}])
