"""Minimum-time rest-to-rest motion, with and without a small input regulariser on joint 2.

Run: python examples/minimum_time.py
"""

from __future__ import annotations

from robotmpc import MinimumTimeProblem, OcpSolver


def main() -> None:
    times = {}
    for R in ((0.0, 0.0), (0.0, 1e-6), (0.0, 1e-4)):
        result = OcpSolver(MinimumTimeProblem(R=R, N=30)).solve().raise_for_status()
        times[R] = result.tf
        print(f"R = diag{R}: tf = {result.tf:.4f} s ({result.iterations} iterations)")
    increase = times[(0.0, 1e-6)] / times[(0.0, 0.0)] - 1
    print(f"the regulariser 1e-6 costs {100 * increase:.2f} % of time")


if __name__ == "__main__":
    main()
