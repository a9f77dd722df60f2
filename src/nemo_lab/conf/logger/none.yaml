# No logger (metrics.json and the printed table only).
