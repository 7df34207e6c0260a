"""Reference planners to compare against: CasADi + IPOPT on the same constraint model."""
