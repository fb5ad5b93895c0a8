"""Closed-loop evaluation: infraction criteria, the route monitor, Leaderboard scoring,
batch evaluation, its files and pictures."""
