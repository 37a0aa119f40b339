"""The planner: the wire contract, the pure planning stages, the adapters and the reports."""
import scancell.cell  # noqa: F401  (applies the thread policy before numpy loads)
