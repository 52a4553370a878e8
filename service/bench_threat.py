"""Moved to `bench.threat` (`python -m bench.threat --rows 1000000`); this name stays only until
the Makefile's bench-threat target and tests/service/test_threat_cli.py import the new one."""

from bench.threat import main, random_pairs

__all__ = ["main", "random_pairs"]

if __name__ == "__main__":
    main()
