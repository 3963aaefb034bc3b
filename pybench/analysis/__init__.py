"""What a run gives: metrics, figures, the comparison table and the offline report."""
