"""The throughput benchmark on a GPU, in one go (target: under 5 minutes).

    python benchmarks/gpu.py            # needs a CUDA build of jax (pip install "jax[cuda12]")

float32, ur5, 10 waypoints, 10 intervals per segment, B = 1, 10, 100, 1000, 10000; a larger
size is skipped once a case took more than a quarter of the 270 s budget. No IPOPT (CPU-only:
benchmarks/throughput.py measures the ratio). Writes benchmarks/results/gpu_throughput.{md,json}.
"""
import jax

import throughput

if __name__ == "__main__":
    if jax.default_backend() != "gpu":
        raise SystemExit(f"no GPU backend (jax sees {jax.devices()}): install a CUDA build of jax")
    throughput.main(["--dtypes", "float32", "--batch-sizes", "1", "10", "100", "1000", "10000",
                     "--ipopt-paths", "0", "--budget", "270", "--name", "gpu_throughput"])
