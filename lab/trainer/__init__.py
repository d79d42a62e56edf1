"""The trainer: ELM fits, cross-validation, Method I / II, the baselines (docs/learning.md)."""
