"""``python -m sb3_mvrl.zoo train|enjoy|record_video|plot ...``"""

from sb3_mvrl.zoo.cli import main

# Guarded: SubprocVecEnv workers started with spawn/forkserver import the main module again
if __name__ == "__main__":
    main()
