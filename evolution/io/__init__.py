"""What every command shares: its command line (cli), its files (files: atomic writes, bounded
reads) and the largest sizes it takes (bounds)."""
