"""The command-line tools: tracker (the main job), study, analyze, identify, calibrate."""
