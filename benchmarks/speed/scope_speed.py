"""Speed of SCOPE encoding on a batch of pose histories, and of scope.dct2 against scipy.

    python -m benchmarks.speed.scope_speed [--batch 4096] [--repeats 10]

Prints, per dtype, the median wall time per batch of: SCOPE(keep=(6, 9)) (the truncated
transform the trial loop runs), the full scope.dct2, scipy.fft.dctn on the same batch (one
worker and all cores), and two alternatives to the cached-basis products: the full transform
followed by slicing, and a torch.fft formulation of the DCT (Makhoul's reordering). Each
figure comes with its largest deviation from scipy, so a fast but wrong variant shows.
"""

import math
import os
import statistics
import time

import numpy as np
import scipy.fft
import torch

import scope
from evolution.io.cli import Parser, run_main, summary


def _fft_dct_last(x: torch.Tensor) -> torch.Tensor:
    # Orthonormal DCT-II along the last axis through one complex FFT of the even/odd reordering.
    n = x.shape[-1]
    v = torch.cat([x[..., 0::2], x[..., 1::2].flip(-1)], dim=-1)
    k = torch.arange(n, dtype=x.dtype, device=x.device)
    twiddle = torch.polar(torch.ones_like(k), -math.pi * k / (2 * n))
    scale = torch.full_like(k, math.sqrt(2.0 / n))
    scale[0] = math.sqrt(1.0 / n)
    return (torch.fft.fft(v, dim=-1) * twiddle).real * scale


def fft_dct2(x: torch.Tensor) -> torch.Tensor:
    return _fft_dct_last(_fft_dct_last(x).transpose(-1, -2)).transpose(-1, -2)


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: caches, allocator, thread pool
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main(argv=None) -> None:
    parser = Parser(prog="python -m benchmarks.speed.scope_speed", description=summary(__doc__))
    parser.add_argument("--batch", type=int, default=4096, help="pose histories per encoding")
    parser.add_argument("--repeats", type=int, default=10, help="timed repeats")
    args = parser.parse_args(argv)

    x64 = np.random.default_rng(0).normal(size=(args.batch, 6, 450))
    reference = scipy.fft.dctn(x64, type=2, norm="ortho", axes=(-2, -1))
    cores = os.cpu_count()
    print(f"batch {args.batch} x 6 x 450, torch {torch.__version__} ({torch.get_num_threads()} threads), "
          f"scipy {scipy.__version__}, {cores} cores; median of {args.repeats}")
    print(f"{'what':44s} {'dtype':8s} {'ms/batch':>9s} {'us/matrix':>10s} {'max err vs scipy':>17s}")
    for dtype in (torch.float32, torch.float64):
        x = torch.from_numpy(x64).to(dtype)
        xn = x.numpy()
        encode, encode_sparse = scope.SCOPE(keep=(6, 9)), scope.SCOPE(keep=(6, 9), sparsity=50)
        rows = [
            ("SCOPE(keep=(6, 9))", lambda: encode(x), reference[..., :6, :9]),
            ("SCOPE(keep=(6, 9), sparsity=50)", lambda: encode_sparse(x), None),
            ("scope.dct2 (cached basis, A_m X A_n^T)", lambda: scope.dct2(x), reference),
            ("scipy.fft.dctn, workers=1", lambda: scipy.fft.dctn(xn, type=2, norm="ortho", axes=(-2, -1)), reference),
            (f"scipy.fft.dctn, workers={cores}",
             lambda: scipy.fft.dctn(xn, type=2, norm="ortho", axes=(-2, -1), workers=cores), reference),
            ("alt: scope.dct2 then slice [:6, :9]", lambda: scope.dct2(x)[..., :6, :9], reference[..., :6, :9]),
            ("alt: torch.fft (Makhoul) full transform", lambda: fft_dct2(x), reference),
        ]
        for name, fn, ref in rows:
            ms = median_ms(fn, args.repeats)
            out = fn()
            err = "" if ref is None else f"{np.abs(np.asarray(out, dtype=np.float64) - ref).max():.1e}"
            print(f"{name:44s} {str(dtype).replace('torch.', ''):8s} {ms:9.2f} {1e3 * ms / args.batch:10.3f} {err:>17s}")


if __name__ == "__main__":
    run_main(main)
