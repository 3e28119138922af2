"""Section 2.7, second half: the millimetre relief -> a closed, checked solid -> STL, 3MF."""
