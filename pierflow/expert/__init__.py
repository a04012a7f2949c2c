"""Chapters 02-03, the expert: the MPC of Eq. (1), expert collection and the dataset."""
