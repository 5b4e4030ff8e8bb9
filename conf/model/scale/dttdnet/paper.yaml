# DTTDNet at the paper preset (experiment=paper): the constructor's defaults are the paper's
# widths (dttd.models.DTTDNet), so nothing is set here.
{}
