"""Speed measurements of the jobs that need the whole stack (collect, evaluate, scale, sensors)."""
