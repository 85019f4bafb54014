"""Make the bundled default map, scanbot/data/office.yaml + office.pgm (our own synthetic office floor).

    python scanbot/data/make_office_map.py
"""

from pathlib import Path

from scanbot.gridmap import save_map
from scanbot.synthetic import office_floor

if __name__ == "__main__":
    grid = office_floor(width_m=16.0, height_m=10.0, resolution_m=0.05, seed=0)
    print(save_map(grid, Path(__file__).with_name("office.yaml")))
