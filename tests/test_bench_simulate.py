"""``voxtrace bench simulate`` prints each ratio beside the figures it divides, and its verdict against the target."""

import contextlib
import io
import re

import pytest

from experiments.bench_simulate import REPLAY_TARGET, TARGET
from experiments.cli import main


def _seconds(text, label):
    return float(re.search(label + r" ([0-9.]+) s", text).group(1))


@pytest.fixture(scope="module")
def out():
    """What a small ``bench simulate`` prints (run once for the module's tests)."""
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["bench", "simulate", "--scene", "builtin:room", "--res", "32", "--width", "64", "--height",
                     "32", "--ao-spp", "2", "--repeats", "1"]) == 0
    return text.getvalue()


def test_bench_simulate_prints_the_ao_replay_against_its_trace_with_a_verdict(out):
    ratio = float(re.search(r"^ratio ([0-9.]+) \(target <= ([0-9.]+)\)\s+(ok|MISSED)$", out, re.M).group(1))
    assert re.search(rf"target <= {re.escape(str(TARGET))}\)\s+{'ok' if ratio <= TARGET else 'MISSED'}$", out, re.M)
    ao = re.search(r"AO frame 64 x 32 x 2 rays at W = 16, 32, 64: .*", out).group(0)
    trace, replay = _seconds(ao, "trace"), _seconds(ao, "replay and cache")
    line = re.search(r"^replay / trace ([0-9.]+) \(target <= ([0-9.]+)\)\s+(ok|MISSED)$", out, re.M)
    # The ratio of the printed seconds, within their rounding (to 1 ms) and the ratio's (to 0.01).
    lo, hi = (replay - 5e-4) / (trace + 5e-4), (replay + 5e-4) / max(trace - 5e-4, 1e-9)
    assert lo - 0.005 <= float(line.group(1)) <= hi + 0.005
    assert float(line.group(2)) == REPLAY_TARGET
    assert line.group(3) == ("ok" if float(line.group(1)) <= REPLAY_TARGET else "MISSED")


def test_bench_simulate_prints_each_stage_apart_with_its_rate(out):
    events = int(re.search(r"stages apart, on one batch of ([0-9,]+) events", out).group(1).replace(",", ""))
    trace = _seconds(out, "  trace:")
    widths = re.findall(r"^  W = (\d+): warp replay ([0-9.]+) s \(([0-9.]+) M lane-steps/s\), cache model "
                        r"([0-9.]+) s \(([0-9.]+) M sectors/s, ([0-9,]+) sectors\)$", out, re.M)
    # The AO frame of 64 x 32 x 2 rays fits one batch, and every width replays all of its events.
    assert [int(w[0]) for w in widths] == [16, 32, 64]
    frame = int(re.search(r"AO frame 64 x 32 x 2 rays at W = 64: ([0-9,]+) lane-steps", out).group(1).replace(",", ""))
    assert events == frame > 0
    assert re.search(rf"at these rates the frame's {frame:,} events need ", out)
    decode = _seconds(out, "  decoding the events, once for the widths:")
    warps = sum(float(w[1]) for w in widths)
    cache = sum(float(w[3]) for w in widths)
    total = re.search(r"the widths together: decoding ([0-9.]+) s \+ warp replay ([0-9.]+) s \+ cache model "
                      r"([0-9.]+) s = ([0-9.]+)x", out)
    assert float(total.group(1)) == decode
    assert abs(float(total.group(2)) - warps) <= 2e-3 and abs(float(total.group(3)) - cache) <= 2e-3
    # Each printed seconds figure is rounded to 1 ms, each ratio to 0.01.
    spent = decode + warps + cache
    lo, hi = (spent - 4e-3) / (trace + 5e-4), (spent + 4e-3) / max(trace - 5e-4, 1e-9)
    assert lo - 0.005 <= float(total.group(4)) <= hi + 0.005
