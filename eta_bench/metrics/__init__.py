"""Bench2Drive scores as pure functions of EpisodeLogs and result records."""
