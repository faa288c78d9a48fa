"""The study harness: presets and the study file (study), running trials on a pool or Ray (execute), publishing (publish), the reproduction statement (reproduce), paths and machine description."""
