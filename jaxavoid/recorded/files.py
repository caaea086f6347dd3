"""Checks of a CommonRoad file before commonroad-io reads it, and the reading itself (host side).

:func:`check_file` reads the XML with the standard library and refuses, as a
:class:`~jaxavoid.core.validation.ValidationError` naming the file and the problem, what commonroad-io would read
with an obscure error or not at all: a missing file, text that is not XML, XML that is not CommonRoad (root
element other than ``<commonRoad>``), a scenario without a planning problem, and a dynamic obstacle without any
state. :func:`open_scenario` then reads it with commonroad-io (imported here, on first use: ``pip install
'jaxavoid[commonroad]'``), with its log messages about deprecated formats silenced.
"""

from __future__ import annotations

import logging
import os
import warnings
import xml.etree.ElementTree as ElementTree
from pathlib import Path as FilePath

from jaxavoid.core.validation import ValidationError

INSTALL_HINT = "jaxavoid.commonroad needs commonroad-io: pip install 'jaxavoid[commonroad]'"


def commonroad_reader():
    """commonroad-io's ``CommonRoadFileReader``; an ImportError with the install command when it is missing."""
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError as error:
        raise ImportError(INSTALL_HINT) from error
    return CommonRoadFileReader


def check_file(path: str | os.PathLike) -> FilePath:
    """The file as a Path, refused (module docstring) when it cannot hold a usable scenario."""
    file = FilePath(path)
    if not file.is_file():
        raise ValidationError(f"{file}: no such file" if not file.exists() else f"{file}: not a file")
    try:
        root = ElementTree.parse(file).getroot()
    except ElementTree.ParseError as error:
        raise ValidationError(f"{file}: not a CommonRoad scenario (not XML: {error})") from None
    except OSError as error:
        raise ValidationError(f"{file}: cannot be read ({error.strerror or error})") from None
    if root.tag != "commonRoad":
        raise ValidationError(f"{file}: not a CommonRoad scenario (root element <{root.tag}>, expected "
                              "<commonRoad>)")
    if root.find("planningProblem") is None:
        raise ValidationError(f"{file}: the scenario has no planning problem (no <planningProblem>): there is "
                              "no ego vehicle to plan for")
    # 2020a files have <dynamicObstacle>, 2018b ones <obstacle> with <role>dynamic</role>
    dynamic = list(root.iter("dynamicObstacle")) + [o for o in root.iter("obstacle")
                                                    if (o.findtext("role") or "").strip() == "dynamic"]
    for obstacle in dynamic:
        if obstacle.find("initialState") is None:
            raise ValidationError(f"{file}: dynamic obstacle {obstacle.get('id')} has no state (no "
                                  "<initialState>)")
    return file


def open_scenario(file: FilePath):
    """(scenario, planning problem set) of a checked file, read by commonroad-io; its failures are refused
    naming the file."""
    reader = commonroad_reader()
    logger = logging.getLogger("commonroad")
    level = logger.level
    logger.setLevel(logging.ERROR)  # "successorRight ... is of deprecated format": true of the NGSIM files, harmless
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return reader(str(file)).open()
    except ValidationError:
        raise
    except Exception as error:  # commonroad-io raises many kinds; the user needs the file and the reason
        raise ValidationError(f"{file}: commonroad-io cannot read it ({type(error).__name__}: {error})") from None
    finally:
        logger.setLevel(level)
