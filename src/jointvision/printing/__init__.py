"""Print-ready boards and markers: layouts (``layout``) written as PDF, SVG and PNG."""
