"""One line per JSON line of benchmarks/step_phases.py or benchmarks/ab_steps.sh (issue #6): code,
case, particles, ms per step, particle-steps per second, the five costliest phases, the PPE and
viscous iterations and, with --timeline, the GPU's busy time per step.

Usage: python benchmarks/summarize_steps.py FILE.jsonl [...]
"""

import json
import sys


def line(d: dict) -> str:
    if "error" in d:
        return f"{d.get('code', '')} {d.get('case')} error: {d['error']}"
    ph = d.get("phases_ms_per_step", {})
    top = " ".join(f"{k}={v:.1f}" for k, v in sorted(ph.items(), key=lambda kv: -kv[1])[:5])
    gpu = f" gpu_busy={d['gpu_busy_ms_per_step']:.1f}" if "gpu_busy_ms_per_step" in d else ""
    return f"{d.get('code', '')} {d['case']} n={d['particles']} {1e3 * d['s_per_step']:.1f} ms/step {d['particle_steps_per_s']:.3g} p-s/s | {top} | ppe it {d.get('ppe_iterations')} visc it {d.get('viscous_iterations')}{gpu}"


if __name__ == "__main__":
    for path in sys.argv[1:]:
        print(f"== {path}")
        with open(path) as f:
            for raw in f:
                raw = raw.strip()
                if raw.startswith("{"):
                    print(line(json.loads(raw)))
