"""footfall.planning"""
