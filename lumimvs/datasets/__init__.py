"""Readers and writers of public multi-view photometric datasets (DiLiGenT-MV)."""
