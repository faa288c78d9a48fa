"""Analysis and reporting: statistics (stats), generated findings (findings), the report (report) and its figures (plots, figure_data, animation)."""
