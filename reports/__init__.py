"""What runs show a person, without Lightning: files written whole or not at all, figures and
Markdown tables. Used by the Lightning modules' reports, the application and the benchmarks."""
