"""footfall.control"""
