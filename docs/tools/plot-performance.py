#!/usr/bin/env python3
"""Draws docs/performance.md's plots from the benches' CSV files.

    cargo bench -p teleop-ground --bench step
    cp target/replay-cost.csv docs/img/replay-cost.csv
    teleop bench fleet --csv docs/img/fleet-processes.csv
    teleop --link-batching bench fleet --csv docs/img/fleet-processes-batched.csv
    teleop bench fleet --in-process --csv docs/img/fleet-cost.csv
    python3 docs/tools/plot-performance.py   # needs: pip install matplotlib

docs/img/replay-cost.png: a station tick's cost against the prediction
horizon; docs/img/fleet-cost.png: the ground loop's time per control period
against the number of vehicles, with the ground, relay and fleet simulator
as three processes (express and batched) and with every node in one, and
the three processes' CPU per vehicle.

Not part of the tests; CI installs nothing for it.
"""

import csv
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DOCS = pathlib.Path(__file__).resolve().parent.parent
LABELS = {
    "ch5": "chapter-5 predictor",
    "replay": "replay, reused (default)",
    "replay_full": "replay, full (reuse = false)",
}


FLEET_RUNS = (
    ("fleet-processes-batched.csv", "3 processes, batched (--link-batching)"),
    ("fleet-processes.csv", "3 processes, express (default)"),
    ("fleet-cost.csv", "every node in one process, express"),
)


def fleet() -> None:
    fig, (ax, cpu) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for name, label in FLEET_RUNS:
        rows = list(csv.DictReader((DOCS / "img" / name).open()))
        n = [int(r["vehicles"]) for r in rows]
        (line,) = ax.plot(n, [float(r["p50_us"]) for r in rows], marker="o", label=f"{label}: p50")
        ax.plot(
            n,
            [float(r["p99_us"]) for r in rows],
            marker="x",
            linestyle="--",
            color=line.get_color(),
            label=f"{label}: p99",
        )
        if "ground_cpu_ms_per_s_per_vehicle" in rows[0]:
            total = [
                sum(float(r[f"{p}_cpu_ms_per_s_per_vehicle"]) for p in ("ground", "relay", "fleet"))
                for r in rows
            ]
            cpu.plot(n, total, marker="o", color=line.get_color(), label=label)
    ax.axhline(2000, color="grey", linewidth=0.8)
    ax.text(1.1, 2150, "deadline: the 2 ms control period (500 Hz)", color="grey", fontsize=8)
    for axes, ylabel, title, legend in (
        (ax, "ground loop time per period (us)", "Ground loop time against fleet size", (6, "lower right")),
        (cpu, "CPU per vehicle, 3 processes together (ms/s)", "CPU per vehicle against fleet size", (7, "upper right")),
    ):
        axes.set_xscale("log", base=2)
        axes.set_yscale("log")
        axes.set_xlabel("vehicles (2 cores)")
        axes.set_ylabel(ylabel)
        axes.set_title(title)
        axes.legend(fontsize=legend[0], loc=legend[1])
        axes.grid(True, which="both", linewidth=0.3)
    fig.tight_layout()
    fig.savefig(DOCS / "img" / "fleet-cost.png")


def main() -> None:
    rows = list(csv.DictReader((DOCS / "img" / "replay-cost.csv").open()))
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for name, label in LABELS.items():
        mine = [r for r in rows if r["predictor"] == name]
        x = [float(r["total_delay_s"]) for r in mine]
        mean = [float(r["mean_us"]) for r in mine]
        p99 = [float(r["p99_us"]) for r in mine]
        (line,) = ax.plot(x, mean, marker="o", label=f"{label}: mean")
        ax.plot(x, p99, marker="x", linestyle="--", color=line.get_color(), label=f"{label}: p99")
    ax.axhline(20, color="grey", linewidth=0.8)
    ax.text(0.3, 16.5, "issue 15: at most 20 us at 2 s", color="grey", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("total delay, both ways (s)")
    ax.set_ylabel("station tick, one vehicle (us)")
    ax.set_title("Cost per 2 ms tick against prediction horizon")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(True, which="both", linewidth=0.3)
    fig.tight_layout()
    fig.savefig(DOCS / "img" / "replay-cost.png")
    fleet()


if __name__ == "__main__":
    main()
