"""The report's studies, reproduced."""
