"""Child-process entry point of one run.

`python -m service.worker` reads {"spec": RunSpec, "campaign": id} as JSON on stdin and writes
{"summary": ..., "events": [...]} as JSON on stdout (libsumo holds one simulation per process,
so every run gets a fresh one). Errors go to stderr with exit code 1.
"""

from __future__ import annotations

import json
import sys


def main() -> int:
    from service.campaign import execute_run

    try:
        job = json.loads(sys.stdin.read())
        out = execute_run(job["spec"], campaign=job.get("campaign", "local"))
    except Exception as exc:
        print(f"run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
