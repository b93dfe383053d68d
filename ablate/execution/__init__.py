"""Execution: the scheduler (skip finished, dedupe, resume), the Ray executor, the worker (the only remote code), progress."""
