"""Baseline solvers (independent of ``jaxadmm``) for the benchmark problems."""
