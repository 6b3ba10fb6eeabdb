"""Group a test-time profile (HPC_MCA_TEST_PROFILE=FILE pytest ...) by test file.

    python tests/profile_report.py FILE [FILE ...] [--tests N]

Prints, per test file, ranked by CPU seconds: the number of tests, the wall seconds, the CPU
seconds of the pytest process and of the subprocesses it waited for (mpiexec and its ranks),
the subprocess launches and the children's share of the CPU; then the N costliest tests.
"""
import argparse
import collections
import json


def load(paths):
    """The rows (one JSON object per line) of all files; a test measured twice (a file
    given twice, a rerun appended) counts once, its last measurement."""
    rows = {}
    for p in paths:
        with open(p) as f:
            for line in f:
                if line.strip():
                    r = json.loads(line)
                    rows[r["nodeid"]] = r
    return list(rows.values())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tests", type=int, default=25, help="how many single tests to list")
    a = ap.parse_args(argv)
    rows = load(a.files)
    by_file = collections.defaultdict(lambda: collections.Counter())
    for r in rows:
        f = by_file[r["nodeid"].split("::")[0]]
        f["n"] += 1
        for k in ("wall_s", "cpu_self_s", "cpu_children_s", "launches"):
            f[k] += r[k]
    cpu = lambda c: c["cpu_self_s"] + c["cpu_children_s"]
    tot = collections.Counter()
    for c in by_file.values():
        tot.update(c)
    print(f"{'file':44s} {'tests':>5s} {'wall s':>8s} {'cpu s':>8s} {'child s':>8s} "
          f"{'launch':>6s} {'child %':>7s}")
    for name, c in sorted(by_file.items(), key=lambda kv: -cpu(kv[1])) + [("TOTAL", tot)]:
        share = 100 * c["cpu_children_s"] / cpu(c) if cpu(c) else 0.0
        print(f"{name:44s} {c['n']:5d} {c['wall_s']:8.1f} {cpu(c):8.1f} "
              f"{c['cpu_children_s']:8.1f} {c['launches']:6d} {share:7.0f}")
    ld = [r["load_1min"] for r in rows]
    print(f"load average (1 min) at test starts: min {min(ld):.2f} mean {sum(ld)/len(ld):.2f} "
          f"max {max(ld):.2f}")
    print(f"\n{a.tests} costliest tests by CPU seconds:")
    for r in sorted(rows, key=lambda r: -(r["cpu_self_s"] + r["cpu_children_s"]))[:a.tests]:
        print(f"{r['cpu_self_s'] + r['cpu_children_s']:8.1f} cpu {r['wall_s']:7.1f} wall "
              f"{r['launches']:3d} launches  {r['nodeid']}")


if __name__ == "__main__":
    main()
