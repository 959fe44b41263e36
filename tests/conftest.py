import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # Landlab's OpenMP threads are slower on small machines
os.environ.setdefault("MPLBACKEND", "Agg")
