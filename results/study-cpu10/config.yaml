# The cpu scale (pipeline/study_presets/cpu.yaml) cut to 10 epochs (validated at 5 and 10)
# so that it fitted one working session beside issue 6's training. Run with
#   python -m pipeline study --scale cpu --config results/study-cpu10/config.yaml --out runs/study-cpu10
name: cpu10
epochs: 10
