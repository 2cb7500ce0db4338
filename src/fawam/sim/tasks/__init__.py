"""The four contact-rich tasks of the paper, one file each."""
