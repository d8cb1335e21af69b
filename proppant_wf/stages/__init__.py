"""Pipeline stages: each reads its inputs from a stage directory and writes its outputs there."""
