"""Chapters 08-09, evaluation: the latency protocol, the benchmark (Table II), ablations (Fig. 5,
Table IV), the calibration of the protocol, and the export of the policy for a robot."""
