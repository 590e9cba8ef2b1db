"""Kernel launches (thunks) per tick of a compiled rollout, read from its HLO text
(``tick_profile.py --dump-hlo FILE``): the thunks of the tick loop's body, each loop inside
it counted times its known trip count (a loop of unknown trip count, as the CPU's root
solves, once: a lower bound).

    python benchmarks/gpu/thunks.py FILE [--ticks-per-iteration 1]

A thunk is what the GPU runtime launches one by one: a fusion (one kernel), a copy (one
memcpy), a custom call (a library kernel); bitcasts, tuples and parameters launch nothing.
A profiler trace misses what carries no op_name metadata, and undercounts (issue 42).
"""

import argparse
import collections
import gzip
import json
import re

LAUNCHES = ("fusion", "copy", "custom-call", "copy-start", "all-reduce", "scatter", "gather",
            "sort", "dot", "convolution", "reduce", "dynamic-update-slice")


def computations(text: str) -> dict:
    comps, cur = {}, None
    for line in text.split("\n"):
        m = re.match(r"^(ENTRY )?%([\w.\-]+) .*\{$", line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            if m.group(1):
                comps["__entry__"] = comps[cur]
            continue
        if line.startswith("}"):
            cur = None
        elif cur:
            comps[cur].append(line)
    return comps


def launches(comps: dict, name: str) -> tuple:
    """``(launches, kinds)`` of one run of computation ``name``."""
    n, kinds = 0, collections.Counter()
    for line in comps[name]:
        m = re.search(r"= .*? ([a-z\-]+)\(", line)
        if not m:
            continue
        op = m.group(1)
        if op == "while":
            body = re.search(r"body=%([\w.\-]+)", line).group(1)
            trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
            k = int(trip.group(1)) if trip else 1
            b, bk = launches(comps, body)
            n += k * b
            for key, v in bk.items():
                kinds[key] += k * v
        elif op in LAUNCHES:
            n += 1
            kinds[op] += 1
    return n, kinds


def tick_launches(text: str) -> dict:
    """The tick loop (the entry's while loop with the most launches per run of its body):
    ``{"tick_body", "launches_per_tick", "by_kind"}``; ``{}`` when the entry has no loop."""
    comps = computations(text)
    loops = [re.search(r"body=%([\w.\-]+)", line).group(1)
             for line in comps["__entry__"] if re.search(r"= .*? while\(", line)]
    if not loops:
        return {}
    best = max(loops, key=lambda b: launches(comps, b)[0])
    n, kinds = launches(comps, best)
    return {"tick_body": best, "launches_per_tick": n, "by_kind": dict(kinds)}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("hlo")
    a = p.parse_args()
    opener = gzip.open if a.hlo.endswith(".gz") else open
    with opener(a.hlo, "rt") as f:
        print(json.dumps(tick_launches(f.read())))


if __name__ == "__main__":
    main()
