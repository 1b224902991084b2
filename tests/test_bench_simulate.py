"""``voxtrace bench simulate`` prints each ratio beside the figures it divides, and its verdict against the target."""

import re

from experiments.bench_simulate import REPLAY_TARGET, TARGET
from experiments.cli import main


def _seconds(text, label):
    return float(re.search(label + r" ([0-9.]+) s", text).group(1))


def test_bench_simulate_prints_the_ao_replay_against_its_trace_with_a_verdict(capsys):
    assert main(["bench", "simulate", "--scene", "builtin:room", "--res", "32", "--width", "64", "--height", "32",
                 "--ao-spp", "2", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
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
