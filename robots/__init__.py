"""The robot models shipped with aprmpc, installed as the data package ``aprmpc.robots``.

``aprmpc.load_robot("three_link")`` finds ``three_link_arm.urdf`` here through
``importlib.resources``, in an editable install and in a wheel alike (see ``setup.py``).
"""
