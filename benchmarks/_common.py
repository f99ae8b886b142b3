"""Shared helpers for benchmarks: the study's flowing state, timing in fresh processes."""
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
CACHE = os.path.join(RESULTS, ".cache")


def study_config(n=10000, box=20.0, theta=25.0, settle=10.0, precision="f64", **contact):
    from taichi_chute.config import Config
    cfg = Config()
    cfg.scene.n_particles = n
    cfg.scene.box_x = cfg.scene.box_z = box
    cfg.scene.theta = theta
    cfg.scene.seed = 2024
    cfg.time.settle_time = settle
    cfg.engine.precision = precision
    for k, v in contact.items():
        setattr(cfg.contact, k, v)
    return cfg


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_child(module_args, timeout=3600):
    """Run ``python -m benchmarks.X ...`` in a fresh process (one ti.init per process) and
    return the JSON it prints on its last line."""
    p = subprocess.run([sys.executable, *module_args], capture_output=True, text=True,
                       timeout=timeout, cwd=os.path.dirname(HERE))
    if p.returncode != 0:
        raise RuntimeError(f"child {module_args} failed:\n{p.stderr[-4000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def save_json(name, payload):
    # a bare name goes to benchmarks/results/; a path (with a directory) is taken as given
    path = name if os.path.dirname(name) else os.path.join(RESULTS, name)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(payload, f, indent=2, default=float)
    os.replace(path + ".tmp", path)
    return path


def median(xs):
    return float(np.median(np.asarray(xs, float)))


class Timer:
    def __enter__(self):
        self.t = time.perf_counter()
        return self

    def __exit__(self, *a):
        self.elapsed = time.perf_counter() - self.t
