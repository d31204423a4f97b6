"""The benchmarks: ``make bench`` (bench/run.py) and the modules it runs.

One BLAS thread, set before numpy loads, as the nodes run (antisway/cli.py): the
controller's products are small, and with OpenBLAS's default (a thread per core) its
helper threads spun beside the step: the hoisting crane's first lift in a fresh process
measured a step CPU p99 of 4.5 ms with them, 0.93 ms with one thread (and its first
step's QP builds 1.3 s against 0.43 s).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
