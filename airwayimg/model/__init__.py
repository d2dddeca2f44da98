"""Cell-based mechanical model of the unfolded airway epithelium."""
