"""Studies, the command line, comparisons and reports: composes adjust, render and measure."""
