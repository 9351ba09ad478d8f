"""Matcher, losses and trainer shared by NeRF-Loc and every baseline."""
