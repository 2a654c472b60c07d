"""footfall.estimation"""
