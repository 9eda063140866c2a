"""How OpenMP's waiting policy changes a training step on a (possibly shared) CPU: one appearance
step (batch 24 at 96x72, fp32, Adam) timed in fresh processes with OMP_WAIT_POLICY unset
(spinning), PASSIVE (what `structvpr` sets), and with one thread, rounds interleaved.

    .venv/bin/python bench/bench_threads.py [--rounds 2] [--steps 10]
"""

import argparse
import os
import subprocess
import sys

STEP = """
import sys, time, torch
from learning import build_model
torch.set_num_threads(int(sys.argv[1]))
torch.manual_seed(0)
m = build_model("appearance")
opt = torch.optim.Adam(m.parameters())
x = torch.rand(24, 3, 72, 96)
def step():
    opt.zero_grad(); m(x).sum().backward(); opt.step()
step()
t0 = time.perf_counter()
for _ in range(int(sys.argv[2])):
    step()
print(1000 * (time.perf_counter() - t0) / int(sys.argv[2]))
"""

VARIANTS = {
    "2 threads, spinning": (2, None),
    "2 threads, PASSIVE": (2, "PASSIVE"),
    "1 thread": (1, None),
}


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    times = {k: [] for k in VARIANTS}
    for _ in range(args.rounds):
        for name, (threads, policy) in VARIANTS.items():
            env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
            if policy:
                env["OMP_WAIT_POLICY"] = policy
            out = subprocess.run(
                [sys.executable, "-c", STEP, str(threads), str(args.steps)],
                env=env,
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            )
            times[name].append(float(out.stdout.strip().splitlines()[-1]))
    print(
        f"load average {os.getloadavg()[0]:.1f}, "
        f"ONEDNN_MAX_CPU_ISA={os.environ.get('ONEDNN_MAX_CPU_ISA', '-')}"
    )
    print("| variant | ms / step, each round |")
    print("| --- | --- |")
    for name, ts in times.items():
        print(f"| {name} | {' / '.join(f'{t:.0f}' for t in ts)} |")


if __name__ == "__main__":
    main()
