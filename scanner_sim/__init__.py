"""The simulated cell hardware: the EC66 controller, the laser line scanner, the assembler."""
import scancell.cell  # noqa: F401  (applies the thread policy before numpy loads)
