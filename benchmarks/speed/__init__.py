"""Speed scripts, each printing the CPU model and MuJoCo's figure from the same run. Tests import none of them."""
