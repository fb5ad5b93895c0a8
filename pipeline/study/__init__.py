"""The paper's studies: the experiment grid, its statistics and its report."""
