"""Logs and questionnaires to tables, statistics, the replication table, figures."""
