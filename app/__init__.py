"""The application above the LightningModules: the CLI's helpers, the demo's stages and report,
sweeps, run folders and configs, the shipped weights' export and checks, folder prediction."""
