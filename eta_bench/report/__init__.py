"""A static results site: leaderboard, per-run and per-route pages, comparisons of two runs."""
from eta_bench.report.site import build_site, serve

__all__ = ["build_site", "serve"]
