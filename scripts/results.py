"""Write the results tables of README.md and docs/*.md from the committed result JSON.

Every measured table in the Markdown sits between two markers that name its JSON file in
docs/results/ and the kind of table made from it::

    <!-- results:default-run run -->
    ...generated: the table, then one provenance line...
    <!-- /results:default-run run -->

A result file is one JSON object: "kind" (what made it), "command" (the command line that
made it), "environment" (the block `repbench run` writes as environment.json: "cpu",
"usable_cpus", "gpus", "packages", "created"), and "results", the rows as the tool wrote them
(for a run: results.json's rows, with "baselines" beside them).

    python scripts/results.py                 rewrite every table in place
    python scripts/results.py --check         exit 1 with a diff where a table differs
    python scripts/results.py --from-run RUN_DIR --name NAME --command "repbench run ..."
                                              make docs/results/NAME.json from a run folder
    python scripts/results.py --from-sweep SWEEP_DIR --name NAME --command "repbench sweep ..."
                                              the same from a sweep folder

A marker whose JSON is absent is left as it is, with a warning; --check counts it as a
difference unless it is named by --allow-missing NAME.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = "docs/results"
MARKER = re.compile(
    r"<!-- results:(?P<name>[\w.-]+) (?P<kind>[\w-]+) -->\n(?P<body>.*?)<!-- /results:(?P=name) (?P=kind) -->",
    re.DOTALL,
)
Doc = dict[str, Any]


# ----------------------------------------------------------------------------- cells
def num(value: Any, fmt: str, scale: float = 1.0) -> str:
    """`value * scale` formatted with `fmt`, or "-" when missing or not finite."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "-"
    return format(value * scale, fmt)


def size_text(n: Any) -> str:
    """Bytes as kB or MB (10^3, 10^6 bytes)."""
    if not isinstance(n, int | float):
        return "-"
    return f"{n / 1e6:.2f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def over_baseline(row: dict[str, Any]) -> str:
    """MB the build added to its process: peak RSS less the RSS just before the build."""
    peak, base = row.get("peak_rss_bytes"), row.get("baseline_rss_bytes")
    return (
        num(peak - base, ".0f", 1e-6)
        if isinstance(peak, int | float) and isinstance(base, int | float)
        else "-"
    )


def times(value: Any, paper: float) -> str:
    """The ratio of a measured value to the paper's, "-" when not measured."""
    return "-" if not isinstance(value, int | float) else f"{value / paper:.3g}x"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def status_row(row: dict[str, Any], width: int) -> list[str] | None:
    """The cells of a row that measured nothing (failed, not applicable), else None."""
    status = row.get("status")
    if status == "ok":
        return None
    if status == "not_applicable":
        text = f"not applicable: {row.get('reason') or 'no reason given'}"
    else:
        text = f"{status or 'failed'}: {row.get('error') or 'no error recorded'}"
    return [str(row.get("name")), text] + [""] * (width - 2)


def by_name(doc: Doc) -> list[dict[str, Any]]:
    return sorted(doc["results"], key=lambda r: str(r.get("name")))


# ----------------------------------------------------------------------------- table kinds
def run_table(doc: Doc) -> str:
    """One row per plugin of a `repbench run`: size, cost, images, geometry, distance."""
    header = ["plugin", "size", "build s", "peak over baseline MB", "query Mpt/s", "PSNR dB (mean ± std)"]
    header += ["SSIM", "Chamfer mm", "F-score", "IoU", "distance MAE mm"]
    out = []
    for r in by_name(doc):
        cells = status_row(r, len(header))
        if cells is None:
            psnr = num(r.get("psnr"), ".2f")
            if r.get("psnr_std") is not None:  # None for one view, or a perfect (infinite) one
                psnr += f" ± {num(r.get('psnr_std'), '.2f')}"
            cells = [
                str(r["name"]),
                size_text(r.get("size_bytes")),
                num(r.get("build_s"), ".2f"),
                over_baseline(r),
                num(r.get("query_rate"), ".2f", 1e-6),
                psnr,
                num(r.get("ssim"), ".3f"),
                num(r.get("chamfer_l1"), ".2f", 1e3),
                num(r.get("fscore"), ".3f"),
                num(r.get("iou"), ".3f"),
                num(r.get("distance_mae"), ".2f", 1e3),
            ]
        out.append(cells)
    return table(header, out)


def distance_table(doc: Doc) -> str:
    """The maps that answer distance queries: errors against the exact distance, rate."""
    header = ["plugin", "distance", "MAE mm", "p95 mm", "MAE < 10 cm mm", "unsafe free", "distance Mpt/s"]
    out = [
        [
            str(r["name"]),
            "signed" if r.get("distance_signed") else "unsigned",
            num(r.get("distance_mae"), ".2f", 1e3),
            num(r.get("distance_p95"), ".2f", 1e3),
            num(r.get("distance_mae_near"), ".2f", 1e3),
            num(r.get("distance_unsafe_free"), ".3f"),
            num(r.get("distance_rate"), ".2f", 1e-6),
        ]
        for r in by_name(doc)
        if r.get("status") == "ok" and r.get("distance_mae") is not None
    ]
    return table(header, out)


def paper_table(doc: Doc) -> str:
    """The paper's sizes and times beside the run's, and its conclusion recomputed (the same
    table and claims as the run's own report, `repbench.bench.report.run_report`)."""
    from repbench.bench.report.run_report import claims_lines, paper_claims, paper_comparison

    rows = [dict(r) for r in doc["results"]]
    header, body = paper_comparison(rows)
    claims = [f"- {line}" for line in claims_lines(paper_claims(rows))]
    return table(header, body) + "\n\n" + "\n".join(claims)


def neural_training_table(doc: Doc) -> str:
    """Seconds of training to 26 and 30 dB held out, per neural plugin, tiny_nerf the baseline."""
    runs = {str(r["plugin"]): r for r in doc["results"]}
    base = runs.get("tiny_nerf", {}).get("time_to_26db_s")
    header = [
        "plugin",
        "seconds to 26 dB (wall / CPU)",
        "ratio to tiny_nerf",
        "seconds to 30 dB (wall / CPU)",
    ]
    header += ["final PSNR dB", "training s", "steps"]
    out = []
    for name, r in runs.items():

        def reach(db: int, r: dict[str, Any] = r) -> str:
            wall = r.get(f"time_to_{db}db_s")
            return "not reached" if wall is None else f"{wall:.1f} / {num(r.get(f'cpu_to_{db}db_s'), '.1f')}"

        t26 = r.get("time_to_26db_s")
        ratio = "1" if name == "tiny_nerf" else (f"{t26 / base:.2f}x" if t26 and base else "-")
        steps = max((p["step"] for p in r.get("curve") or []), default=None)
        out.append(
            [
                *(name + (" (baseline)" if name == "tiny_nerf" else ""), reach(26), ratio, reach(30)),
                *(
                    num(r.get("final_test_psnr"), ".2f"),
                    num(r.get("train_seconds"), ".1f"),
                    str(steps or "-"),
                ),
            ]
        )
    return table(header, out)


def slope(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of log y against log x (k in y ~ c x^k), positive points only."""
    pts = [(math.log(x), math.log(y)) for x, y in points if x > 0 and y > 0]
    if len({p[0] for p in pts}) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)


def scaling_table(doc: Doc) -> str:
    """Exponents k of cost against train pixels per plugin, over views / over image size."""
    metrics = [("cpu_s", "CPU time"), ("build_s", "wall time"), ("build_memory_bytes", "build memory")]
    metrics += [("size_bytes", "size")]
    header = ["plugin", *(f"k {label}" for _, label in metrics), "build memory at the largest setting"]
    header += ["memory / (input + output)"]
    out = []
    for name in sorted({str(r["plugin"]) for r in doc["results"]}):
        recs = [r for r in doc["results"] if r["plugin"] == name and r.get("status") == "ok"]
        cells = [name]
        for key, _ in metrics:
            ks = []
            for factor in ("views", "size"):
                pts = [(float(r["train_pixels"]), float(r[key])) for r in recs if factor in r["series"]]
                ks.append(num(slope(pts), ".2f"))
            cells.append(" / ".join(ks))
        big = max(recs, key=lambda r: r["train_pixels"])
        cells.append(
            f"{num(big['build_memory_bytes'], '.0f', 1e-6)} MB over {num(big['input_bytes'], '.0f', 1e-6)} MB in"
            f" ({big['views']} views of {big['size']} px)"
        )
        cells.append(num(big.get("memory_ratio"), ".1f"))
        out.append(cells)
    return table(header, out)


def noise_table(doc: Doc) -> str:
    """Each plugin's PSNR, F-score and distance error at every noise level of a noise sweep."""
    levels = list(doc.get("levels") or dict.fromkeys(r["factors"]["noise"] for r in doc["results"]))
    cell = {(r["factors"]["plugin"], r["factors"]["noise"]): r for r in doc["results"]}
    names = ", ".join(f"`{Path(level).stem}`" for level in levels)
    header = ["plugin", f"PSNR dB ({names})", "F-score", "distance MAE mm"]
    out = []
    for plugin in sorted({p for p, _ in cell}):
        rows = [cell.get((plugin, level), {}) for level in levels]
        out.append(
            [
                plugin,
                " / ".join(num(r.get("psnr"), ".2f") for r in rows),
                " / ".join(num(r.get("fscore"), ".3f") for r in rows),
                " / ".join(num(r.get("distance_mae"), ".2f", 1e3) for r in rows),
            ]
        )
    return table(header, out)


def online_table(doc: Doc) -> str:
    """Per plugin of a `repbench run --online`: frames kept in real time, per-frame latency
    (median, p95, max: wall ms; CPU median ms), its growth with the map, the first query after
    new frames (the work a map deferred, median wall ms), and the final online map against the
    batch map (PSNR dB, F-score)."""
    header = ["plugin", "kept in real time", "latency median ms", "p95 ms", "max ms", "CPU median ms"]
    header += ["slope ms/100 frames", "first query ms", "PSNR online / batch", "F-score online / batch"]
    out = []
    for r in by_name(doc):
        cells = status_row(r, len(header))
        if cells is None:
            online = r.get("online") or {}
            fast, live = online.get("fast") or {}, online.get("realtime") or {}
            final, batch = online.get("final") or {}, online.get("batch") or {}
            kept = live.get("kept_fraction")
            cells = [
                str(r["name"]),
                "-" if kept is None else f"{100 * kept:.0f} % at {num(live.get('fps'), '.3g')} Hz",
                num(fast.get("latency_median_s"), ".1f", 1e3),
                num(fast.get("latency_p95_s"), ".1f", 1e3),
                num(fast.get("latency_max_s"), ".1f", 1e3),
                num(fast.get("cpu_median_s"), ".1f", 1e3),
                num(fast.get("latency_slope_s_per_frame"), ".2f", 1e5),
                num(fast.get("ready_median_s"), ".1f", 1e3),
                f"{num(final.get('psnr'), '.2f')} / {num(batch.get('psnr'), '.2f')}",
                f"{num(final.get('fscore'), '.3f')} / {num(batch.get('fscore'), '.3f')}",
            ]
        out.append(cells)
    return table(header, out)


def suite_table(doc: Doc, *, table: bool = True) -> str:
    """A suite's mean rank of every plugin on each headline metric over the cases that ran
    (`table`), then its verdict sentences (the same code as the suite's own pages,
    bench.report.suite_*)."""
    from repbench.bench.report import suite_stats, suite_text
    from repbench.bench.report.suite_report import declared_cases

    rows = doc["results"]
    ran = {r.get("case") for r in rows}
    cases = [c for c in declared_cases(doc["suite"]) if c[0] in ran]
    stats = suite_stats.aggregate(cases, rows)
    names = ", ".join(c[0] for c in cases)
    seeds = sorted({int(r["seed"]) for r in rows})
    suite = doc["suite"]
    intro = (
        f"Suite {suite.get('name')}, {len(cases)} case(s) ({names}), seeds {seeds}; "
        f"neural budget: {suite.get('budget') or 'the profile'}."
    )
    if table:
        intro += " Mean rank over the cases (1 is best; plugins whose 95 % intervals overlap share a rank):"
    blocks: list[Any] = [suite_text.Para([intro])]
    blocks += [suite_text.mean_rank_table(stats)] if table else []
    blocks.append(suite_text.Items([[line] for line in suite_text.verdict(stats)]))
    return suite_text.to_markdown(blocks).strip()


KINDS: dict[str, Callable[[Doc], str]] = {
    "run": run_table,
    "distance": distance_table,
    "paper": paper_table,
    "neural-training": neural_training_table,
    "scaling": scaling_table,
    "noise": noise_table,
    "online": online_table,
    "suite": suite_table,
    "suite-verdict": lambda doc: suite_table(doc, table=False),
}


# ----------------------------------------------------------------------------- provenance
def provenance(doc: Doc, link: str) -> str:
    """One line: where the numbers come from (file, command, CPU, cores, GPU, versions, date)."""
    env = doc.get("environment") or {}
    pkgs = env.get("packages") or {}
    gpus = ", ".join(g.get("name", "?") for g in env.get("gpus") or []) or "no GPU"
    cores = env.get("usable_cpus") or env.get("cpu_count") or "?"
    o3d = pkgs.get("open3d-cpu") or pkgs.get("open3d") or "not recorded"
    date = str(env.get("created") or "?")[:10]
    return (
        f"Generated from [{link.rsplit('/', 1)[-1]}]({link}) by `scripts/results.py`: `{doc.get('command', '?')}`"
        f" on {env.get('cpu', '?')} ({cores} cores), {gpus}, torch {pkgs.get('torch') or 'not recorded'},"
        f" Open3D {o3d}, {date}."
    )


def render(name: str, kind: str, md_file: Path, root: Path) -> str | None:
    """The generated text between the markers, or None when the JSON is absent."""
    path = root / RESULTS / f"{name}.json"
    if not path.is_file():
        return None
    doc = json.loads(path.read_text(encoding="utf-8"))
    if kind not in KINDS:
        raise SystemExit(
            f"{md_file}: unknown table kind {kind!r} in marker results:{name} (one of {sorted(KINDS)})"
        )
    link = Path(os.path.relpath(path, md_file.parent)).as_posix()
    return KINDS[kind](doc) + "\n\n" + provenance(doc, link) + "\n"


def rewrite(text: str, md_file: Path, root: Path, missing: list[str]) -> str:
    def sub(m: re.Match[str]) -> str:
        body = render(m["name"], m["kind"], md_file, root)
        if body is None:
            missing.append(m["name"])
            return m[0]
        return f"<!-- results:{m['name']} {m['kind']} -->\n{body}<!-- /results:{m['name']} {m['kind']} -->"

    # markers inside fenced code blocks are examples (docs/results.md shows one): left alone
    parts = re.split(r"(^```.*?^```[^\n]*$)", text, flags=re.MULTILINE | re.DOTALL)
    return "".join(part if part.startswith("```") else MARKER.sub(sub, part) for part in parts)


def markdown_files(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


# ----------------------------------------------------------------------------- a run folder
def from_run(run_dir: Path, name: str, command: str, root: Path) -> Path:
    """docs/results/NAME.json from a run folder: its results.json, environment.json and
    run.json (the options: capture, profile, plugins), and the command that made it."""
    results = json.loads((run_dir / "results.json").read_text(encoding="utf-8"))
    env = json.loads((run_dir / "environment.json").read_text(encoding="utf-8"))
    run = run_dir / "run.json"
    info = json.loads(run.read_text(encoding="utf-8")) if run.is_file() else {}
    doc = {"kind": "run", "command": command, "environment": env, "run": info, **results}
    out = root / RESULTS / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return out


def from_sweep(sweep_dir: Path, name: str, command: str, root: Path) -> Path:
    """docs/results/NAME.json from a sweep folder: its sweep.json (kind, levels, options), every
    run's row under runs/ (with its "factors"), and the environment of this machine now (a
    sweep folder records none; the conversion is made where the sweep ran)."""
    sys.path.insert(0, str(root))
    from repbench.bench.environment import collect_environment

    info = json.loads((sweep_dir / "sweep.json").read_text(encoding="utf-8"))
    rows = [json.loads(p.read_text(encoding="utf-8")) for p in sorted((sweep_dir / "runs").glob("*.json"))]
    doc = {
        "kind": info.get("kind", "sweep"),
        "command": command,
        "environment": collect_environment(),
        "levels": list(info.get("levels") or {}),
        "sweep": {k: info.get(k) for k in ("created", "profile", "factors", "options")},
        "results": rows,
    }
    if info.get("kind") == "suite":  # its cases, seeds and budget: what the rows are of
        doc["suite"] = info.get("suite")
    out = root / RESULTS / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 with a diff on a difference")
    ap.add_argument(
        "--allow-missing", action="append", default=[], metavar="NAME", help="a JSON that may be absent"
    )
    ap.add_argument("--root", type=Path, default=ROOT, help="the repository (default: this script's)")
    ap.add_argument("--from-run", type=Path, metavar="RUN_DIR", help="make docs/results/NAME.json from a run")
    ap.add_argument(
        "--from-sweep", type=Path, metavar="SWEEP_DIR", help="make docs/results/NAME.json from a sweep"
    )
    ap.add_argument("--name", help="with --from-run/--from-sweep: the result file's name")
    ap.add_argument("--command", help="with --from-run/--from-sweep: the command line that made it")
    args = ap.parse_args(argv)
    root = args.root.resolve()
    if args.from_run:
        if not (args.name and args.command):
            ap.error("--from-run needs --name and --command")
        print(from_run(args.from_run, args.name, args.command, root))
        return 0
    if args.from_sweep:
        if not (args.name and args.command):
            ap.error("--from-sweep needs --name and --command")
        print(from_sweep(args.from_sweep, args.name, args.command, root))
        return 0
    failed = False
    for md in markdown_files(root):
        if not md.is_file():
            continue
        rel = md.relative_to(root).as_posix()
        old = md.read_text(encoding="utf-8")
        missing: list[str] = []
        new = rewrite(old, md, root, missing)
        for name in dict.fromkeys(missing):
            refused = args.check and name not in args.allow_missing
            what = "error" if refused else "warning"
            print(
                f"{what}: {rel}: {RESULTS}/{name}.json is missing; its table is left as it is",
                file=sys.stderr,
            )
            failed |= refused
        if new == old:
            continue
        if args.check:
            diff = difflib.unified_diff(old.splitlines(True), new.splitlines(True), rel, f"{rel} (generated)")
            sys.stdout.writelines(diff)
            failed = True
        else:
            md.write_text(new, encoding="utf-8")
            print(f"rewrote {rel}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
