"""The environments: the CON task stream every env shares, the env contract, the scene splits and the
official protocols, the navigation planners and the experts that use them, and the two envs
(``maze/``: ConMaze-v0, ``room/``: ConRoom-v0)."""
