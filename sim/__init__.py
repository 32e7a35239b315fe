"""The wheeled-mobile-robot simulator and the paper's experiments."""
