"""Chapters 04-07, the policies: networks, the rectified flow (Eq. 4-9), the PIER-Flow controller
with its feasibility selector (Eq. 10) and backends, the baselines (BC, DDPM/DDIM, CBF) and the trainer."""
