"""fleetsafe.service: everything with I/O around the assist (studies, runs, CLI, store).

fleetsafe's processes share the cores one run per process (campaign workers, warm run
processes), and nothing in them multiplies matrices large enough for more than one BLAS
thread. OpenBLAS (numpy's, scipy's) starts one thread per core as it loads, and those
spin at their start: ~0.1 s of CPU per library and process, ~0.2 s of each run process's
warm-up, taken from the runs beside it. Unless the environment says otherwise
(``OPENBLAS_NUM_THREADS`` set and not empty), importing this package before numpy makes it
one thread, for this process and the processes it starts (`BLAS_THREADS_VARIABLE`)."""

import os

BLAS_THREADS_VARIABLE = "OPENBLAS_NUM_THREADS"
if not os.environ.get(BLAS_THREADS_VARIABLE, "").strip():  # empty: OpenBLAS takes every core
    os.environ[BLAS_THREADS_VARIABLE] = "1"
