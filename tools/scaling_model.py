#!/usr/bin/env python
"""A performance model of the engine on P = 1 ... 1024 ranks: time per step and parallel
efficiency for weak and strong scaling, from kernel rates measured on this machine and the
latency and bandwidth of a network (parameters).

    python tools/scaling_model.py                       # docs/scaling.png, docs/scaling.csv
    python tools/scaling_model.py --rates rates.json    # kernel rates and overheads measured
    python tools/scaling_model.py --check measured.csv  # model against measured P = 1, 2, ...

Per rank and step (strips along x, each rank a strip of width W/P):

    T(P) = compute + overhead + communication
    compute = (zones + ghost zones) / R_zone + (automata + ghost work) / R_automaton
    overhead = o_1 (one rank: K steps per compiled call) or o_P (several ranks: the stages
               called one by one with an exchange between them), per step
    communication = sum over the exchange rounds of (alpha + bytes / beta)
                    + the step's reduction, alpha ceil(log2 P) + 48 B / beta

The rounds are the ones the code makes (summary.json "traffic"): the grid's ghost node
columns (NODE_NF = 5 doubles per node, a column per side and part), the automata's four stage
exchanges (18 doubles per ghost automaton: kinematics 6, mean stress 2, stresses 8, forces 2;
ghosts within max(1.5 d, h) + skin of the strip), and one reduction. A strip cannot be
narrower than the ghost layer of the automata (nor hold less than one grid column): beyond
that P the code refuses to start (``hpc-mca check --ranks P`` says so), and the model stops.

Cases: ``friction`` (jobs/friction.toml: 250 nm wide, 6000 zones + 900 automata, strong
scaling), ``spot_weak`` (the contact spot widened with P, 250 nm per rank: weak scaling),
``lamb_1e8`` (a 10 000 x 10 000-zone Lamb half-space: strong scaling of a grid-only job).
Networks: ``infiniband`` (alpha 1.5 us, beta 10 GB/s per link) and ``shared`` (one node,
alpha 0.4 us, beta 8 GB/s per rank pair, the memory bandwidth shared).
"""
import argparse
import csv
import json
import math
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# defaults: kernel rates per core and per-step overheads measured on the development
# machine (docs/performance.md; replace with --rates for another machine)
DEFAULT_RATES = {
    "zone_rate": 1.0e7,          # zone-steps/s per core, small strips (in cache)
    "automaton_rate": 5.0e6,     # automaton-steps/s per core
    "overhead_1": 5e-6,          # s per step on one rank (compiled blocks of K steps)
    "overhead_P": 60e-6,         # s per step on several ranks (Python between the stages)
    "exchange_s": 3e-6,          # s of software cost per exchange round (pack, start, wait)
}
NETWORKS = {"infiniband": {"alpha": 1.5e-6, "beta": 10e9},
            "shared": {"alpha": 0.4e-6, "beta": 8e9}}
NODE_NF = 5
GHOST_FIELDS = 6 + 2 + 8 + 2      # doubles per ghost automaton per step, four exchanges


def case(name):
    """Geometry of a case: width (m), columns, grid rows, automata rows, d, h."""
    if name in ("friction", "spot_weak"):
        # jobs/friction.toml: 250 nm wide, h = d = 2.5 nm; grid 40 + 20 rows, 9 automata rows
        return {"width": 2.5e-7, "cols": 100, "grid_rows": 60, "grid_parts": 2,
                "mca_rows": 9, "d": 2.5e-9, "h": 2.5e-9, "skin": 0.1}
    if name == "lamb_1e8":
        return {"width": 10.0, "cols": 10000, "grid_rows": 10000, "grid_parts": 1,
                "mca_rows": 0, "d": 0.0, "h": 1e-3, "skin": 0.1}
    raise ValueError(name)


def step_time(c, P, rates, net, weak=False):
    """(seconds per step, breakdown dict) of case c on P ranks, or None beyond its limit."""
    cols = c["cols"] * (P if weak else 1)
    width = c["width"] * (P if weak else 1)
    strip = width / P
    cols_r = cols / P
    if cols_r < 1:
        return None
    ghost = 0.0
    if c["mca_rows"]:
        ghost = max(1.5 * c["d"], c["h"]) + c["skin"] * c["d"]
        if P > 1 and strip < ghost:
            return None
    zones_r = cols_r * c["grid_rows"]
    automata_r = cols_r * c["mca_rows"] * (c["h"] / c["d"] if c["d"] else 0)
    ghost_zones = (c["grid_rows"] if P > 1 else 0)           # the ghost zone column
    ghost_automata = 2 * (ghost / c["d"]) * c["mca_rows"] if (P > 1 and c["mca_rows"]) else 0
    compute = (zones_r + ghost_zones) / rates["zone_rate"] + \
        (automata_r + 0.5 * ghost_automata) / rates["automaton_rate"]
    if P == 1:
        return compute + rates["overhead_1"], {"compute": compute, "overhead":
                                               rates["overhead_1"], "comm": 0.0}
    alpha, beta = net["alpha"], net["beta"]
    halo_bytes = 2 * c["grid_parts"] * (c["grid_rows"] / c["grid_parts"] + 1) * NODE_NF * 8
    rounds = [halo_bytes]
    if c["mca_rows"]:
        per = ghost_automata * 8
        rounds += [per * 6, per * 2, per * 8, per * 2]     # the four stage exchanges
    comm = sum(alpha + b / beta + rates["exchange_s"] for b in rounds)
    comm += alpha * math.ceil(math.log2(P)) + 48 / beta
    overhead = rates["overhead_P"]
    return compute + overhead + comm, {"compute": compute, "overhead": overhead, "comm": comm}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", help="JSON with zone_rate, automaton_rate, overhead_1, "
                                    "overhead_P, exchange_s")
    ap.add_argument("--check", help="CSV of measured times (case, ranks, us_per_step)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "scaling.png"))
    args = ap.parse_args()
    rates = dict(DEFAULT_RATES)
    if args.rates:
        with open(args.rates) as f:
            rates.update(json.load(f))
    Ps = [2 ** k for k in range(11)]
    rows = []
    for name, weak in (("friction", False), ("spot_weak", True), ("lamb_1e8", False)):
        c = case(name)
        t1 = step_time(c, 1, rates, NETWORKS["shared"], weak)[0]
        for net_name, net in NETWORKS.items():
            for P in Ps:
                r = step_time(c, P, rates, net, weak)
                if r is None:
                    rows.append({"case": name, "network": net_name, "ranks": P,
                                 "us_per_step": float("nan"), "efficiency": float("nan")})
                    continue
                t, parts = r
                eff = (t1 / t) if weak else t1 / (P * t)
                rows.append({"case": name, "network": net_name, "ranks": P,
                             "us_per_step": t * 1e6, "efficiency": eff,
                             **{f"{k}_us": v * 1e6 for k, v in parts.items()}})
    csv_path = os.path.splitext(args.out)[0] + ".csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    measured = []
    if args.check:
        with open(args.check) as f:
            measured = list(csv.DictReader(f))
        for m in measured:
            c = case(m["case"])
            weak = m["case"] == "spot_weak"
            r = step_time(c, int(m["ranks"]), rates, NETWORKS["shared"], weak)
            if r:
                print(f"{m['case']:>10} P={m['ranks']:>3}: measured {float(m['us_per_step']):8.1f}"
                      f" us/step, model {r[0] * 1e6:8.1f} us/step")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = {"friction": "C0", "spot_weak": "C1", "lamb_1e8": "C2"}
    labels = {"friction": "jobs/friction.toml (strong)", "spot_weak":
              "contact spot, 250 nm per rank (weak)", "lamb_1e8": "1e8-zone Lamb (strong)"}
    for name in styles:
        for net_name, ls in (("infiniband", "-"), ("shared", ":")):
            sel = [r for r in rows if r["case"] == name and r["network"] == net_name]
            P = [r["ranks"] for r in sel]
            axes[0].loglog(P, [r["us_per_step"] for r in sel], ls, color=styles[name],
                           marker="o", ms=3,
                           label=f"{labels[name]}, {net_name}" if ls == "-" else None)
            axes[1].semilogx(P, [r["efficiency"] for r in sel], ls, color=styles[name],
                             marker="o", ms=3)
    for m in measured:
        axes[0].loglog([int(m["ranks"])], [float(m["us_per_step"])], "kx")
    axes[0].set_xlabel("ranks P")
    axes[0].set_ylabel("time per step (µs)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].set_title("model: time per step (solid InfiniBand, dotted one node)", fontsize=9)
    axes[1].set_xlabel("ranks P")
    axes[1].set_ylabel("parallel efficiency")
    axes[1].set_ylim(0, 1.05)
    axes[1].set_title("efficiency (weak: T(1)/T(P); strong: T(1)/(P T(P)))", fontsize=9)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(args.out, csv_path)


if __name__ == "__main__":
    main()
