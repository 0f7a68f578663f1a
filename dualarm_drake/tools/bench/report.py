"""BENCHMARKS.md: the headline figures, their targets, before / after, and the
sections (rendered by `sections`) from the raw results of `cli.run_benchmarks`.

Each headline is a line "<figure>: <value>" of its own, which
`read_headlines` reads back.
"""

import math

from dualarm_drake.tools.bench.sections import render_sections, spread

HEADLINE_LOOP = "closed loop / bare plant"
HEADLINE_PEER = "closed loop / Drake built-ins loop"
HEADLINE_LOGGING = "logging / closed loop"
HEADLINE_FORCE = "force-loop scenario / transport loop"
HEADLINE_CLIK = "CLIK / DoDifferentialInverseKinematics"
HEADLINE_FLOOR = "CLIK update / floor"

# figure: (where in the results, target (an upper bound), what it is)
HEADLINES = {
    HEADLINE_LOOP: (("closed_loop", "ratio"), 1.5,
                    "CPU time of the shipped transport loop over the bare plant's (its gravity torques at q0)"),
    HEADLINE_PEER: (("closed_loop", "ratio_peer"), 0.8,
                    "over the same station driven by Drake's own systems (two DifferentialInverseKinematicsIntegrator "
                    "+ JointStiffnessController, section 1)"),
    HEADLINE_LOGGING: (("logging", "paired", "share"), 0.10,
                       "share of the shipped loop's time that its logging takes: the loop with its logger plus the "
                       "post-run derivation of the logged columns, against the loop without logger (the same "
                       "safety-monitor checks), log period 5 ms; the two loops advance alternately 50 ms at a time, "
                       "so both see the same machine (section 1, Logging; whole runs timed apart: below)"),
    HEADLINE_FORCE: (("closed_loop", "force_to_loop"), 1.15,
                     "the squeeze scenario (force loop (3.61): the wrist sensor every tick) over the transport loop, "
                     "same horizon"),
    HEADLINE_CLIK: (("clik", "ratio_dodiffik"), 0.25,
                    "our CLIK update over DoDifferentialInverseKinematics on the same task (section 2)"),
    HEADLINE_FLOOR: (("clik", "ratio_floor"), 2.0,
                     "our CLIK update over the floor: two Jacobians + one damped 12x14 solve (section 2)"),
}


def _lookup(results, path):
    node = results
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def headline_values(results) -> dict:
    """figure -> median (None where the results do not have it, e.g. an older "before" run)."""
    out = {}
    for name, (path, _, _) in HEADLINES.items():
        s = _lookup(results, path)
        out[name] = None if s is None else float(s["median"])
    return out


def read_headlines(text: str) -> dict:
    """The headline figures of a BENCHMARKS.md text (lines "<figure>: <value>")."""
    out = {}
    for line in text.splitlines():
        for key in HEADLINES:
            if line.startswith(key + ": "):
                out[key] = float(line[len(key) + 2:])
    return out


def _library(env):
    return env.get("library_commit") or env.get("git")


def _fmt(x, digits=2):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _before_after_rows(results, before):
    """(figure, before, after, digits) rows beyond the headlines."""
    rows = []
    cl, bcl = results["closed_loop"], before.get("closed_loop", {})
    # The logging headline's figure from whole runs timed one after the other (what the
    # headline was before the paired measurement; its spread is the drift between runs).
    rows.append(("logging / closed loop, whole runs timed apart", _lookup(bcl, ("logging_share", "median")),
                 cl["logging_share"]["median"], 2))
    rows.append(("real-time factor (transport)", _lookup(bcl, ("real_time_factor", "median")),
                 cl["real_time_factor"]["median"], 2))
    rows.append(("closed loop, us per 1 ms tick", bcl.get("loop_us_per_tick"), cl["loop_us_per_tick"], 0))
    rows.append(("bare plant, us per tick", bcl.get("bare_us_per_tick"), cl["bare_us_per_tick"], 0))
    for name, value in cl.get("us_per_tick", {}).items():
        if name not in ("closed loop", "bare plant"):
            rows.append((f"{name}, us per tick", _lookup(bcl, ("us_per_tick", name)), value, 0))
    for name, key in (("logging in the loop (without the derivation), us per tick", "logging_in_loop_us_per_tick"),
                      ("logging incl. the derivation, us per tick", "logging_us_per_tick")):
        if key in cl:
            rows.append((name, _lookup(bcl, (key, "median")), cl[key]["median"], 0))
    if "derivation_us_per_sample" in cl:
        rows.append(("derivation of the logged columns after the run, us per log sample",
                     bcl.get("derivation_us_per_sample"), cl["derivation_us_per_sample"], 0))
    lg, blg = results.get("logging", {}), before.get("logging", {})
    if lg:
        rows.append(("logging, us per log sample (hot loop, all signals)", blg.get("total_per_sample_us"),
                     lg["total_per_sample_us"], 0))
        situ, bsitu = lg.get("in_situ", {}), blg.get("in_situ", {})
        if situ:
            rows.append(("logged signals in situ, us per log sample", bsitu.get("all_signals_per_sample_us"),
                         situ["all_signals_per_sample_us"], 0))
            for name, us in situ["per_sample_us"].items():
                rows.append((f"logged signals of {name} in situ, us per log sample",
                             _lookup(bsitu, ("per_sample_us", name)), us, 0))
    bu, bb = results["build_up"]["increment_us"], before.get("build_up", {}).get("increment_us", {})
    for name in bu:
        rows.append((f"in-loop cost of {name.lstrip('+ ')}, us per tick", bb.get(name), bu[name], 0))
    ai, bi = results["isolated"]["systems"], before.get("isolated", {}).get("systems", {})
    for name in ai:
        rows.append((f"isolated {name}, us per tick", _lookup(bi, (name, "per_tick_us")), ai[name]["per_tick_us"], 1))
    apc, bpc = results["clik"]["per_call_us"], before.get("clik", {}).get("per_call_us", {})
    for name in apc:
        rows.append((f"{name}, us per call", _lookup(bpc, (name, "median")), apc[name]["median"], 1))
    return rows


def render_markdown(results, before=None) -> str:
    env = results["environment"]
    heads = headline_values(results)
    L = ["# Benchmarks", ""]
    L.append("Generated by `dualarm bench` (`python benchmarks/run.py`, `dualarm_drake.tools.bench.bench_main`); "
             "do not edit by hand." + (" **Quick mode: smoke-run numbers, not for reading.**" if results["quick"]
                                       else ""))
    L.append("")
    L.append("Headline figures (medians of interleaved repetitions, ratios within one process):")
    L.append("")
    for name in HEADLINES:
        L.append(f"{name}: {_fmt(heads[name])}")
        L.append("")
    L.append("| figure | now (min .. max) | target | met | what it is |")
    L.append("| --- | ---: | ---: | :---: | --- |")
    for name, (path, target, what) in HEADLINES.items():
        s = _lookup(results, path)
        met = "" if s is None else ("yes" if s["median"] <= target else "no")
        L.append(f"| {name} | {'n/a' if s is None else spread(s)} | <= {target:g} | {met} | {what} |")
    L.append("")
    if before is not None:
        b_env = before.get("environment", {})
        b_heads = headline_values(before)
        L.append("## Before / after")
        L.append("")
        L.append(f"Before: library at {_library(b_env)} ({b_env.get('date')})"
                 + (f", {before['note']}" if before.get("note") else "")
                 + f"; after: library at {_library(env)} ({env['date']}); measured on this machine by the benchmark "
                 f"code of {b_env.get('bench_commit')} (before) and {env.get('bench_commit')} (after); each column "
                 "is its own run (the ratios are within a run).")
        L.append("")
        L.append("| figure | before | after | target |")
        L.append("| --- | ---: | ---: | ---: |")
        for name, (_, target, _) in HEADLINES.items():
            L.append(f"| {name} | {_fmt(b_heads[name])} | {_fmt(heads[name])} | <= {target:g} |")
        for name, b, a, digits in _before_after_rows(results, before):
            L.append(f"| {name} | {_fmt(b, digits)} | {_fmt(a, digits)} | |")
        L.append("")
    L.append("## Machine")
    L.append("")
    L.append(f"- {env.get('cpu', '?')}, {env['cpus']} CPUs, {env['platform']}; load average at start "
             f"{', '.join(f'{x:.2f}' for x in env['load_average'])}, at end "
             f"{', '.join(f'{x:.2f}' for x in env.get('load_average_end', []))} (shared machine)")
    L.append(f"- Python {env['python']}, Drake {env['drake']}, numpy {env['numpy']}, Pinocchio "
             f"{env['pinocchio'] or 'not installed'}; dualarm_drake {env.get('git')} (library at {_library(env)}); "
             f"run {env['date']}, "
             f"{results['elapsed_s']:.0f} s")
    L.append("")
    L.extend(render_sections(results, {name: target for name, (_, target, _) in HEADLINES.items()}))
    return "\n".join(L)
