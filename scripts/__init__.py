"""impactgym command-line programs: dataset generation, training, evaluation, demo, benchmark."""
