"""Where metrics go inside the library: TensorBoard event files (the terminal and figures are the CLI's)."""
