"""Route files: CARLA Leaderboard XML, route authoring (the paper's method), statistics
and drawing."""
