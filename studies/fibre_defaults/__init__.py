"""How the bundled knees' default [[fibre]] sets were constructed (prints the TOML)."""
