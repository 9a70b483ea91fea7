#!/usr/bin/env python3
"""Summarises a `cargo bench -p robocal --bench pipeline` run from criterion's estimates.

    python3 pipeline/benches/report.py [--criterion target/criterion] [--svg docs/images/performance-growth.svg]

Prints a Markdown table of every benchmark's median (ms), the session's ratio to its decode
floor, and, for the growth groups, the least-squares line t = a + b·n with its R² and the
largest relative departure from it; writes the growth plot as SVG (no plotting library
needed: three panels of points and their fitted line).
"""

import argparse
import json
import pathlib
import sys


def median_ms(d: pathlib.Path):
    f = d / "new" / "estimates.json"
    if not f.exists():
        return None
    e = json.loads(f.read_text())
    return e["median"]["point_estimate"] / 1e6


def fit_line(xs, ys):
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys))
    b = sxy / sxx
    a = my - b * mx
    ss_res = sum((y - a - b * x) ** 2 for x, y in zip(xs, ys))
    ss_tot = sum((y - my) ** 2 for y in ys)
    r2 = 1 - ss_res / ss_tot if ss_tot > 0 else 1.0
    worst = max(abs(y - a - b * x) / y for x, y in zip(xs, ys))
    return a, b, r2, worst


PANELS = [
    ("scan_frames", "scan frames"),
    ("poses", "calibration poses"),
    ("pixels", "pixels per image (millions)"),
]


def svg(growth, out: pathlib.Path):
    w, h, pad = 300, 240, 46
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{3 * w}" height="{h}" '
        f'font-family="DejaVu Sans, sans-serif" font-size="11">',
        f'<rect width="{3 * w}" height="{h}" fill="white"/>',
    ]
    for i, (key, label) in enumerate(PANELS):
        pts = growth.get(key)
        if not pts:
            continue
        scale = 1e-6 if key == "pixels" else 1.0
        xs = [x * scale for x, _ in pts]
        ys = [y for _, y in pts]
        a, b, r2, _ = fit_line(xs, ys)
        x0, x1 = 0.0, max(xs) * 1.08
        y1 = max(ys) * 1.15
        ox = i * w

        def px(x):
            return ox + pad + (x - x0) / (x1 - x0) * (w - pad - 12)

        def py(y):
            return h - pad + 8 - y / y1 * (h - pad - 20)

        parts.append(
            f'<line x1="{px(x0)}" y1="{py(0)}" x2="{px(x1)}" y2="{py(0)}" stroke="black"/>'
        )
        parts.append(
            f'<line x1="{px(x0)}" y1="{py(0)}" x2="{px(x0)}" y2="{py(y1)}" stroke="black"/>'
        )
        for k in range(5):
            yv = y1 * k / 4
            parts.append(
                f'<text x="{px(x0) - 4}" y="{py(yv) + 4}" text-anchor="end">{yv:.0f}</text>'
            )
        for xv in xs:
            parts.append(
                f'<text x="{px(xv)}" y="{py(0) + 14}" text-anchor="middle">{xv:g}</text>'
            )
        parts.append(
            f'<text x="{ox + w / 2}" y="{h - 6}" text-anchor="middle">{label}</text>'
        )
        parts.append(
            f'<text x="{ox + 12}" y="{py(y1 / 2)}" transform="rotate(-90 {ox + 12} {py(y1 / 2)})" '
            f'text-anchor="middle">ms per session</text>'
        )
        parts.append(
            f'<line x1="{px(x0)}" y1="{py(a)}" x2="{px(x1)}" y2="{py(a + b * x1)}" '
            f'stroke="#d95f02" stroke-width="1.5"/>'
        )
        for x, y in zip(xs, ys):
            parts.append(f'<circle cx="{px(x)}" cy="{py(y)}" r="3.5" fill="#1b9e77"/>')
        parts.append(
            f'<text x="{px(x0) + 8}" y="{py(y1) + 12}">{a:.0f} ms + {b:.3g} ms × n, R² = {r2:.4f}</text>'
        )
    parts.append("</svg>")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(parts) + "\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--criterion", default="target/criterion")
    ap.add_argument("--svg", default="docs/images/performance-growth.svg")
    a = ap.parse_args()
    root = pathlib.Path(a.criterion)
    if not root.is_dir():
        sys.exit(f"{root}: no criterion results (run cargo bench -p robocal --bench pipeline)")
    print("| benchmark | median, ms |")
    print("|---|---|")
    rows = {}
    for group in ["stage", "session", "archive", "inflate"]:
        g = root / group
        if not g.is_dir():
            continue
        for d in sorted(g.iterdir()):
            m = median_ms(d)
            if m is not None:
                rows[f"{group}/{d.name}"] = m
                print(f"| {group}/{d.name} | {m:.2f} |")
    floor = rows.get("session/decode_floor")
    for k in ["session/calibrate", "session/pipeline"]:
        if floor and k in rows:
            print(f"\n{k} / session/decode_floor = {rows[k] / floor:.2f}")
    growth = {}
    g = root / "growth"
    if g.is_dir():
        for key, _ in PANELS:
            d = g / key
            if not d.is_dir():
                continue
            pts = []
            for p in d.iterdir():
                m = median_ms(p)
                if m is not None and p.name.isdigit():
                    pts.append((int(p.name), m))
            growth[key] = sorted(pts)
        print("\n| growth | n | median, ms |\n|---|---|---|")
        for key, pts in growth.items():
            for n, m in pts:
                print(f"| {key} | {n} | {m:.1f} |")
        for key, pts in growth.items():
            if len(pts) >= 2:
                xs, ys = [x for x, _ in pts], [y for _, y in pts]
                a0, b0, r2, worst = fit_line(xs, ys)
                print(
                    f"{key}: t = {a0:.1f} ms + {b0:.4g} ms × n, R² = {r2:.4f}, "
                    f"largest departure {100 * worst:.1f}%"
                )
        svg(growth, pathlib.Path(a.svg))
        print(f"\nplot: {a.svg}")


if __name__ == "__main__":
    main()
