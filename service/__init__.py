"""fleetsafe.service: everything with I/O around the assist (studies, runs, CLI, store)."""
