"""Orchestration of dustcollide: CLI, planning, database, scheduling, workers, reports."""
