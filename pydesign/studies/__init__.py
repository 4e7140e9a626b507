"""Studies built on the core: logs (data), identification (identify), the quantization
sweep (sweep), the paper's experiments (paper) and their HTML reports (report)."""
