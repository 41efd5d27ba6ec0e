"""Pure numpy logic of the Krazy World and Krazy Maze environments (no Gymnasium in here)."""
