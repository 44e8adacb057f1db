"""The grid world core: pure numpy, no Ray or torch imports."""
