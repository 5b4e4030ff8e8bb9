# DenseFusion at the paper preset (experiment=paper): the constructor's defaults are the
# official release's widths (dttd.models.DenseFusion), so nothing is set here.
{}
