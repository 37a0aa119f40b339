"""The robot role of the cell, whichever arm fills it: what is checked before motion, the replay memory, and
the real Elite EC66's adapter."""
