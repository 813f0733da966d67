"""The particle filter rows of ``boomstate bench``: N = 1024 on the whole reference run (one
thread and all threads), the per-sample call, and the scaling in N.

The scaling rows time a stretch of the recording (fewer steps for larger N, so that every row
takes about as long) after an untimed lead-in of LEAD_IN steps, so that the start-up spell
(a wide cloud, resampled more often) is not in the figures; past it a step costs about the
same anywhere, as every step propagates and weighs every particle.
"""

from __future__ import annotations

import time

from appliance.bench.stats import stats, time_live
from observers.estimate import rmse
from observers.model.params import load_params
from observers.pf import ParticleFilter, choose_backend
from observers.tuning import load_pf_tuning

SCALING = ((1_000, 4_000), (10_000, 1_000), (100_000, 150))  # (particles, steps timed)
LEAD_IN = 300


def _time_runs(pf: ParticleFilter, arrays, steps: int, repeats: int,
               lead_in: int = 0) -> list[float]:
    """Seconds for ``steps`` steps after ``lead_in`` untimed ones, per repeat."""
    u_hold, u_now, z, present, dt = arrays
    lead = slice(0, lead_in)
    timed = slice(lead_in, lead_in + steps)
    times = []
    for _ in range(repeats):
        pf.start(z[0], present[0], u_now[0])
        pf.run(u_hold[lead], u_now[lead], z[lead], present[lead], dt[lead])
        t = time.perf_counter()
        pf.run(u_hold[timed], u_now[timed], z[timed], present[timed], dt[timed])
        times.append(time.perf_counter() - t)
    return times


def _filter(params, tuning, n: int, backend: str, mask) -> ParticleFilter:
    """A particle filter as estimate runs one: with the unknowns the sensor set observes."""
    pf = ParticleFilter(params, tuning, particles=n, backend=backend)
    pf.use_sensors(mask)
    return pf


def bench_pf(arrays, truth, repeats: int = 5, scaling=SCALING) -> dict:
    """Time the particle filter on prepared arrays (u_hold, u_now, z, present, dt), with the
    unknowns their sensor set observes (observers.augment)."""
    params, tuning = load_params(), load_pf_tuning()
    mask = arrays[3].any(axis=0)
    n_steps = arrays[2].shape[0]
    chosen = choose_backend(tuning, 1024, "cpu")  # the GPU has its own: bench --gpu
    rows = {}
    for backend in ("serial", "parallel"):
        pf = _filter(params, tuning, 1024, backend, mask)
        _time_runs(pf, arrays, 50, 1)  # load the kernels
        reps = repeats if backend == chosen else max(3, repeats // 2)
        rows[backend] = stats(_time_runs(pf, arrays, n_steps, reps), n_steps)
    u_hold, u_now, z, present, dt = arrays
    pf = _filter(params, tuning, 1024, "cpu", mask)
    pf.start(z[0], present[0], u_now[0])
    run = pf.run(u_hold, u_now, z, present, dt)
    accuracy = rmse(run, truth) if truth is not None else None
    live_steps = min(n_steps, 5000)
    live = time_live(pf, arrays, live_steps, 3)
    table = []
    for n, steps in scaling:
        lead_in = min(LEAD_IN, n_steps // 2)
        steps = min(steps, n_steps - lead_in)
        row = {"particles": n, "steps_timed": steps, "lead_in_steps": lead_in}
        for backend in ("serial", "parallel"):
            pf = _filter(params, tuning, n, backend, mask)
            row[backend] = stats(_time_runs(pf, arrays, steps, 3, lead_in), steps)
        best = min(("serial", "parallel"), key=lambda b: row[b]["median"])
        row.update(best=best, us_per_step=row[best]["median"],
                   ns_per_particle_step=row[best]["median"] / n * 1e3,
                   auto_backend=choose_backend(tuning, n, "cpu"))
        table.append(row)
    return {
        "pf_particles": 1024, "pf_backend": chosen,
        "pf_us_per_step": rows[chosen]["median"],
        "pf_stats": rows,
        "pf_calc_s": rows[chosen]["median"] * n_steps * 1e-6,
        "pf_live_us_per_step": stats(live, live_steps)["median"],
        "pf_live_stats": stats(live, live_steps),
        "pf_rmse": accuracy,
        "pf_resampling": tuning.resampling, "pf_roughening": tuning.roughening,
        "pf_scaling": table,
        "pf_augmented": ",".join(pf.names),
    }


def format_pf(r: dict) -> list[str]:
    def row(name, s):
        return (f"  {name:<34} {s['median']:10.2f} us/step   (min {s['min']:.2f}, max "
                f"{s['max']:.2f}, {s['repeats']} repeats)")

    lines = ["", f"Particle filter, N = {r['pf_particles']}, {r['pf_resampling']} resampling "
                 f"(auto picks {r['pf_backend']}), carrying "
                 f"{r.get('pf_augmented') or 'no unknowns'}:",
             row("PF, one thread", r["pf_stats"]["serial"]),
             row("PF, all threads", r["pf_stats"]["parallel"]),
             row("PF, per-sample call (live path)", r["pf_live_stats"]),
             f"  40 s data set: {r['pf_calc_s']:.2f} s of calculation (the paper: 78.8 s CPU, "
             "12.2 s GPU)"]
    if r["pf_rmse"]:
        lines.append("  RMSE " + ", ".join(f"{k} {v:.4f}" for k, v in r["pf_rmse"].items()))
    lines += ["", "  particles   steps   one thread us   all threads us   ns/particle-step"
                  "   auto"]
    for t in r["pf_scaling"]:
        lines.append(f"  {t['particles']:>9,} {t['steps_timed']:>7} "
                     f"{t['serial']['median']:>15.1f} {t['parallel']['median']:>16.1f} "
                     f"{t['ns_per_particle_step']:>18.1f}   {t['auto_backend']}")
    return lines
