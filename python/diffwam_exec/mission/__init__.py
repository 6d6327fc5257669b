"""Missions: the stages and their completion, prompt rewriting, and the built-in missions."""
