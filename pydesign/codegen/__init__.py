"""Code generation: C99 (and float32 C) from the certified, quantized observer."""
