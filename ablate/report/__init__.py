"""Reporting: checkpoint rules, statistics with honest intervals, tables (md/csv/tex), figures, captions -> reports/<study>/."""
